"""The motors' thrust per newton commanded, k_i, per quad (or one for all), and the
payload's mass m0, from hover holds and gentle motion with the quads' masses known.

Quad i obeys m_i a_i = k_i f_i b3_i - m_i g e3 + T_i u_i with an unknown cable tension
T_i along u_i (quad -> attachment point). Projecting perpendicular to u_i removes it:

    k_i P_i f_i b3_i = m_i P_i (a_i + g e3),     P_i = I - u_i u_i^T,

two equations per sample, linear in k_i; the information is the thrust's component
across the cable, so it vanishes when the cables are parallel to the thrust. Then the
whole system's momentum gives m0 from the k_i found:
sum_i k_i f_i b3_i = m0 (a0 + g e3) + sum_i m_i (a_i + g e3).

Three things keep the intervals honest:

- accelerations come from the mocap positions by a Savitzky-Golay second derivative D2;
  the force side gets the same filter, as D2 of the force's double time integral, so
  both sides of each equation are smoothed alike. The projection comes after the
  smoothing, so a cable that turns within the window (0.21 s) lets a little tension in:
  keep the motion gentle (sways slower than about 1.5 s a period);
- the regressor P_i f_i b3_i is measured (mocap attitude and cable direction), and its
  noise is correlated with the equation's residual (the cable direction's noise lets
  the tension leak in). When the true regressor is zero, least squares returns a number
  between 0 and m_i g / (m_i g + T_i), set by the mix of noises, with a tight interval.
  So k_i is an instrumental-variable estimate: the instrument is the regressor two
  blocks earlier, whose mocap noise is independent of this block's but whose geometry (a
  hover hold, a slow swing) is the same. Its interval is Anderson-Rubin's, valid however
  weak the instrument: a geometry without information gives an unbounded interval;
- everything is averaged in non-overlapping blocks at least the filter window long, and
  the covariance is the blocks' scatter with their neighbours' cross terms (the filter
  reaches one block into the next; block means of a second derivative telescope, so
  neighbours are anti-correlated), the payload mass's including the k_i's.
"""

from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import cumulative_trapezoid
from scipy.ndimage import binary_erosion
from scipy.signal import savgol_filter
from scipy.stats import chi2

from ..model.linalg import rotations_from_quaternions
from ..model.params import SystemParams
from .estimate import Estimate, ResidualSeries, Z95, block_rows, long_run_covariance, \
    uniform_runs

# The model's gravitational acceleration (SystemParams' default), m/s^2.
GRAVITY = SystemParams.gravity
# First-stage F statistic below which an instrument counts as weak (Stock and Yogo's
# rule of thumb): the payload mass's interval is then taken over the k_i's whole intervals.
WEAK_INSTRUMENT_F = 10.0
_E3 = np.array([0.0, 0.0, 1.0])


@dataclass
class ThrustFit:
    """Thrust scales and payload mass as identified."""

    thrust_scale: list       # Estimate per quad ("quad[i].thrust_scale", no unit), or one
                             # common to all ("thrust_scale")
    payload_mass: Estimate   # m0, kg
    instrument_strength: np.ndarray  # first-stage F per thrust scale (< 10: little information)
    blocks: int              # blocks used per quad (after the instrument's lag)
    t: np.ndarray            # times of the samples used, s
    perpendicular: np.ndarray  # per quad, measured minus fitted perpendicular force, N, (k, n, 3)
    momentum: np.ndarray     # total momentum balance's residual, N, (k, 3)
    warnings: list = field(default_factory=list)  # what the caller should know, in words

    @property
    def estimates(self):
        """The estimates in report order."""
        return [*self.thrust_scale, self.payload_mass]

    @property
    def residuals(self):
        """Per quad the perpendicular-force residual, and the momentum balance's."""
        n = self.perpendicular.shape[1]
        return ([ResidualSeries(f"quad[{i}].perpendicular_force", self.t,
                                self.perpendicular[:, i], "N") for i in range(n)]
                + [ResidualSeries("payload.momentum", self.t, self.momentum, "N")])


def _anderson_rubin(a, b, adjacent, name):
    """k with a_B - k b_B zero-mean over blocks B: the estimate sum a / sum b, its Wald std
    and Anderson-Rubin interval {k: (sum a - k sum b)^2 <= chi2_1 Var(sum a - k sum b)}."""
    S = long_run_covariance(np.column_stack([a, b]), adjacent)
    A, B = a.sum(), b.sum()
    k = A / B
    std = np.sqrt(max(S[0, 0] - 2 * k * S[0, 1] + k * k * S[1, 1], 0.0)) / abs(B)
    c = chi2.ppf(0.95, 1)
    # (A - k B)^2 - c (Saa - 2 k Sab + k^2 Sbb) <= 0, a quadratic alpha k^2 - 2 beta k + gamma.
    alpha = B * B - c * S[1, 1]
    beta = A * B - c * S[0, 1]
    gamma = A * A - c * S[0, 0]
    if alpha > 0:
        root = np.sqrt(max(beta * beta - alpha * gamma, 0.0))
        low, high = (beta - root) / alpha, (beta + root) / alpha
    else:
        # The instrument cannot tell k from infinity: the set is unbounded.
        low, high = -np.inf, np.inf
    # First-stage F: how far sum b stands from zero in its own (centred) noise.
    spread = long_run_covariance(b - b.mean(), adjacent)[0, 0]
    F = B * B / spread if spread > 0 else np.inf
    return Estimate(name, float(k), float(low), float(high), "1", float(std)), F


def _filter(x, window, h, deriv):
    """Savitzky-Golay (cubic) along axis 0; deriv 2 gives accelerations, m/s^2."""
    return savgol_filter(x, window, 3, deriv=deriv, delta=h, axis=0, mode="interp")


def fit_thrust_and_payload(t, thrust_cmd, quad_pos, quad_quat, payload_pos, payload_quat,
                           attachment_points, quad_masses, *, max_thrust=np.inf, delay=0.0,
                           mask=None, window=0.21, block=0.25, instrument_lag=2,
                           common_scale=False, gravity=GRAVITY, known_quad_force=None,
                           known_payload_force=None):
    """Identify each quad's thrust scale k_i (true thrust / commanded) and the payload mass.

    t: row times, s (uniform between dropped frames, where it is cut); thrust_cmd: (N, n)
    commanded thrust, N, as sent on each row and held to the next; quad_pos: (N, n, 3)
    quad positions, m, world; quad_quat: (N, n, 4) quad attitudes [w, x, y, z];
    payload_pos: (N, 3) payload centre of mass, m; payload_quat: (N, 4) its attitude;
    attachment_points: (n, 3) cable attachment points in the payload frame, m;
    quad_masses: (n,) kg, known; max_thrust: (n,) or scalar, N, the firmware's clamp on
    the command; delay: the command-to-motion delay, s (fit_attitude_axis's tau); mask:
    (N,) rows to use (hover holds, gentle motion, taut cables; default all); window: the
    Savitzky-Golay window, s; block: the averaging block, s (at least the window: short
    blocks, many of them, keep the scatter's own estimate steady); instrument_lag: blocks
    between a block and its instrument (2 keeps their noise independent); common_scale:
    one k for all quads; gravity: m/s^2; known_quad_force (N, n, 3) and
    known_payload_force (N, 3): forces on the bodies besides thrust, gravity and the
    cables that the model knows (air drag at the measured velocities), N, world; they are
    taken out of the measured side (default none). Returns a ThrustFit.
    """
    h, pieces = uniform_runs(t, "fit_thrust_and_payload: t")
    t = np.asarray(t, float)
    N = len(t)
    fcmd = np.asarray(thrust_cmd, float).reshape(N, -1)
    n = fcmd.shape[1]
    xq = np.asarray(quad_pos, float).reshape(N, n, 3)
    x0 = np.asarray(payload_pos, float).reshape(N, 3)
    m = np.asarray(quad_masses, float).reshape(n)
    rho = np.asarray(attachment_points, float).reshape(n, 3)
    W = 2 * int(round(window / h / 2)) + 1
    B = int(round(block / h))
    if B < W:
        raise ValueError(f"block ({block} s) must be at least the filter window ({window} s)")
    if instrument_lag < 2:
        raise ValueError("instrument_lag: at least 2 blocks, or the instrument's noise "
                         "overlaps the block's through the filter")
    wanted = np.ones(N, bool) if mask is None else np.asarray(mask, bool).reshape(N)
    b3 = rotations_from_quaternions(np.asarray(quad_quat, float).reshape(N * n, 4))[:, :, 2]
    b3 = b3.reshape(N, n, 3)
    R0 = rotations_from_quaternions(np.asarray(payload_quat, float).reshape(N, 4))
    attach = x0[:, None, :] + np.einsum("kab,nb->kna", R0, rho)
    clamped = np.clip(fcmd, 0.0, np.broadcast_to(np.asarray(max_thrust, float), (n,)))
    Dq = np.zeros((N, n, 3)) if known_quad_force is None else \
        np.asarray(known_quad_force, float).reshape(N, n, 3)
    D0 = np.zeros((N, 3)) if known_payload_force is None else \
        np.asarray(known_payload_force, float).reshape(N, 3)
    use = np.zeros(N, bool)
    F, aq, u, dq = np.full((4, N, n, 3), np.nan)
    d0 = np.full((N, 3), np.nan)
    a0 = np.full((N, 3), np.nan)
    # Each run between dropped frames on its own: the filters need uniform samples.
    for a, b in pieces:
        if b - a < 2 * W:
            continue
        k = np.arange(b - a)
        # The thrust in force on each row, averaged over the row's own frame [t - h/2,
        # t + h/2]: the clamped commands, held from send time + delay, interpolated there.
        where = k - delay / h - 0.5
        f = np.column_stack([np.interp(where, k, clamped[a:b, i]) for i in range(n)])
        force = f[:, :, None] * b3[a:b]
        # D2 of the double integral: the accelerations' own filter applied to the force
        # (its mean taken out first so the integral stays small, and put back after).
        mean = force.mean(axis=0)
        twice = cumulative_trapezoid(cumulative_trapezoid(force - mean, dx=h, axis=0,
                                                          initial=0), dx=h, axis=0, initial=0)
        F[a:b] = _filter(twice, W, h, 2) + mean
        aq[a:b] = _filter(xq[a:b], W, h, 2)
        a0[a:b] = _filter(x0[a:b], W, h, 2)
        dq[a:b] = _filter(Dq[a:b], W, h, 0)
        d0[a:b] = _filter(D0[a:b], W, h, 0)
        cable = _filter(attach[a:b] - xq[a:b], W, h, 0)
        u[a:b] = cable / np.linalg.norm(cable, axis=-1, keepdims=True)
        # Only rows whose whole filter window lies inside the mask, with a command before.
        use[a:b] = binary_erosion(wanted[a:b] & (where >= 0), np.ones(W, bool), border_value=0)

    def perp(v):
        return v - np.sum(v * u, axis=-1, keepdims=True) * u

    X = perp(F)                                         # (N, n, 3), N
    Y = m[None, :, None] * perp(aq + gravity * _E3) - perp(dq)     # (N, n, 3), N
    idx = block_rows(use, B)
    count = len(idx)
    if count <= instrument_lag + 1:
        raise ValueError(f"fit_thrust_and_payload: {count} blocks of {block} s in the masked "
                         f"rows; need more than {instrument_lag + 1}")
    Xb, Yb, Fb, Ab, Vb, Db = (v[idx].mean(axis=1) for v in
                              (X, Y, F, aq + gravity * _E3, a0 + gravity * _E3,
                               dq.sum(axis=1) + d0))
    # Blocks with an instrument: the block instrument_lag earlier, in the same run.
    start = idx[:, 0]
    prev = np.arange(count) - instrument_lag
    ok = (prev >= 0) & (start - start[np.clip(prev, 0, None)] == instrument_lag * B)
    rows = np.flatnonzero(ok)
    adjacent = start[rows[1:]] - start[rows[:-1]] == B
    Z = Xb[rows - instrument_lag]
    a = np.sum(Z * Yb[rows], axis=-1)                   # (b, n)
    b = np.sum(Z * Xb[rows], axis=-1)
    groups = [list(range(n))] if common_scale else [[i] for i in range(n)]
    names = ["thrust_scale"] if common_scale else [f"quad[{i}].thrust_scale" for i in range(n)]
    fits = [_anderson_rubin(a[:, g].sum(1), b[:, g].sum(1), adjacent, nm)
            for g, nm in zip(groups, names)]
    scales = [e for e, _ in fits]
    strength = np.array([F_ for _, F_ in fits])
    k = np.empty(n)
    for g, e in zip(groups, scales):
        k[g] = e.value

    # m0 = sum_B v.(sum_i k_i F_i - sum_i m_i A_i) / sum_B v.v, with the joint sandwich
    # over the k's estimating equations and this one, so the k's uncertainty comes along.
    V, Fr, Ar = Vb[rows], Fb[rows], Ab[rows]
    w = np.einsum("bnc,n->bc", Fr, k) - np.einsum("bnc,n->bc", Ar, m) + Db[rows]
    vv = np.sum(V * V, axis=1)
    m0 = float(np.sum(V * w) / np.sum(vv))
    p = len(groups)
    psi = np.column_stack([a[:, g].sum(1) - k[g[0]] * b[:, g].sum(1) for g in groups]
                          + [np.sum(V * w, axis=1) - m0 * vv])
    G = np.zeros((p + 1, p + 1))
    for j, g in enumerate(groups):
        G[j, j] = -b[:, g].sum()
        G[p, j] = np.sum(np.einsum("bnc,bc->bn", Fr[:, g], V))
    G[p, p] = -vv.sum()
    Ginv = np.linalg.inv(G)
    cov = Ginv @ long_run_covariance(psi, adjacent) @ Ginv.T
    std_m0 = float(np.sqrt(cov[p, p]))
    warnings = []
    if all(e.bounded for e in scales) and strength.min() >= WEAK_INSTRUMENT_F:
        mass = Estimate.normal("payload_mass", m0, std_m0, "kg")
    else:
        # A weak instrument's Wald std is not to be trusted: take m0 over the k's whole
        # Anderson-Rubin intervals (m0 is linear in k), plus its own noise at the estimate.
        slope = np.array([np.sum(np.einsum("bnc,bc->bn", Fr[:, g], V)) for g in groups]) / vv.sum()
        lows = np.array([e.low for e in scales]) - [k[g[0]] for g in groups]
        highs = np.array([e.high for e in scales]) - [k[g[0]] for g in groups]
        with np.errstate(invalid="ignore"):
            down = np.sum(np.minimum(slope * lows, slope * highs))
            up = np.sum(np.maximum(slope * lows, slope * highs))
        noise = Z95 * np.sqrt(max(cov[p, p] - slope @ cov[:p, :p] @ slope, 0.0))
        mass = Estimate("payload_mass", m0, m0 + down - noise, m0 + up + noise, "kg", std_m0)
        warnings.append(f"weak information on the thrust scale (first-stage F "
                        f"{strength.min():.3g} < {WEAK_INSTRUMENT_F}): the cables are nearly "
                        f"along the thrust; fly with the cables splayed or with sideways motion")
    # Residuals on the samples used (for plots), with the fitted k and m0.
    used = np.zeros(N, bool)
    used[idx.ravel()] = True
    perpendicular = (Y - k[None, :, None] * X)[used]
    momentum = (np.einsum("knc,n->kc", F, k) - np.einsum("knc,n->kc", aq + gravity * _E3, m)
                + dq.sum(axis=1) + d0 - m0 * (a0 + gravity * _E3))[used]
    return ThrustFit(thrust_scale=scales, payload_mass=mass, instrument_strength=strength,
                     blocks=len(rows), t=t[used], perpendicular=perpendicular,
                     momentum=momentum, warnings=warnings)
