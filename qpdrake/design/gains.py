"""Leader model and PAC/CAC follower gains: structure, a baseline, and structured LQR.

Gains act on the minimal coordinates z = [dx0, eta0, s_1..s_n, rates] of
linearize.py. The leader (quad 0) is the person, modelled as PD on the payload
position (``leader_gain``). Follower i >= 1 feeds back only the payload's
attitude error and rate (PAC) and its own cable's (CAC):

    du_i = -(K_eta0 eta0 + K_eta0dot eta0') - (K_xi s_i + K_xidot s_i')

with K_eta0, K_eta0dot 3x3 and K_xi, K_xidot 3x2 (s_i = C^T xi_i; the online
errors e_R0 and C^T e_q_i equal eta0 and s_i to first order).

Structured LQR (``design_follower_gains``): minimise the LQR cost
J = E[int z^T Q z + du^T R du] over unit-covariance initial states in the
controllable subspace, over gains with exactly that pattern, by L-BFGS with
the analytic gradient (Levine & Athans 1970; Rautert & Sachs 1997), starting
from the full LQR gain projected onto the pattern when that is stabilising.
"""

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from scipy.linalg.lapack import dtrsyl as _trsyl

from .controllability import kalman_decomposition
from ..control.gains import FollowerGains, LeaderModel
from .coordinates import MinimalLayout
from .linearize import analytic_design_model, quad_position_jacobians


@dataclass
class GainDesignSettings:
    """Weights of the structured LQR design (Bryson's rule: 1 / acceptable value^2)."""

    # "structured_lqr" or "baseline" (the hand-tuned reference gains).
    method: str = "structured_lqr"
    # Refine the design-model gains on the linearized full loop (quad attitudes, PIDs),
    # same PAC/CAC pattern; see loop_design.py for why this matters.
    refine_on_full_loop: bool = True
    # Acceptable payload position error, m.
    position: float = 1.0
    # Acceptable payload attitude error, rad.
    payload_attitude: float = 0.05
    # Acceptable cable angle, rad.
    cable_angle: float = 0.02
    # Acceptable payload velocity, m/s.
    velocity: float = 1.0
    # Acceptable payload and cable angular rates, rad/s.
    angular_rate: float = 0.5
    # Acceptable thrust-vector deviation per quad, N.
    thrust: float = 0.05
    # Acceptable quad tilt and body rate (full-loop design only), rad and rad/s.
    quad_attitude: float = 0.2
    quad_rate: float = 3.0
    # Baseline (hand-tuned) natural frequency and damping of PAC and CAC, rad/s and 1.
    baseline_frequency: float = 3.0
    baseline_damping: float = 0.7
    # Guaranteed decay rate beta, 1/s: the cost is weighted by exp(2 beta t)
    # (Anderson & Moore's prescribed degree of stability), so every controllable
    # mode decays at least this fast.
    decay_rate: float = 0.3
    # Delay the single-model refinement (models: single) designs for, s (0: none): a
    # first-order Pade model of it sits on every error the followers read. Mocap sampling,
    # differenced rates, computation and the command link add about 15 ms at 100 Hz; a real
    # link adds its latency and jitter on top. On two_quad_rod, refined for 0.03 s the rod
    # flies 40 ms of mocap latency and crashes at 50 ms; the robust design (the default)
    # flies 0 to 70 ms (docs/linearization.md, section 7).
    design_delay_s: float = 0.03
    # "robust": refine on every delay of robust_delays_s at once, each with the nominal
    # mechanism and with the payload mass and the cable lengths off by robust_spread
    # (design/robust_design.py); "single": on the nominal model with design_delay_s only,
    # the design before the lab's link was designed for.
    models: str = "robust"
    # Delays the robust design holds on, s (a Pade model of each on every error).
    robust_delays_s: list[float] = field(default_factory=lambda: [0.0, 0.04, 0.08])
    # Relative spread of payload mass and cable length the robust design holds on (0.2: +-20 %).
    robust_spread: float = 0.2
    # Optimiser iteration limits: design model, and the (costlier) full-loop refinement.
    max_iterations: int = 2000
    refine_iterations: int = 150

    def validate(self, where="gain_design"):
        """Raise ValueError naming the field when a setting is unusable; returns self."""
        if self.method not in ("structured_lqr", "baseline"):
            raise ValueError(f"{where}.method: expected 'structured_lqr' or 'baseline', got "
                             f"{self.method!r}")
        if self.models not in ("robust", "single"):
            raise ValueError(f"{where}.models: expected 'robust' or 'single', got "
                             f"{self.models!r}")
        delays = self.robust_delays_s
        if (not isinstance(delays, list) or not delays or not all(
                isinstance(d, (int, float)) and np.isfinite(d) and 0 <= d <= 0.5 for d in delays)):
            raise ValueError(f"{where}.robust_delays_s: expected a non-empty list of delays in "
                             f"[0, 0.5] s, got {delays!r}")
        for name, low, high in (("robust_spread", 0.0, 0.9), ("design_delay_s", 0.0, 0.5)):
            v = getattr(self, name)
            if not np.isfinite(v) or not low <= v <= high:
                raise ValueError(f"{where}.{name}: must be in [{low:g}, {high:g}], got {v!r}")
        return self


def follower_matrix(gains, n):
    """The follower rows (3(n-1) x MinimalLayout(n).size; N/rad, N s/rad) of ``gains``
    (FollowerGains) acting on the minimal coordinates z."""
    L = MinimalLayout(n)
    K = np.zeros((3 * (n - 1), L.size))
    for f in range(n - 1):
        rows, i = slice(3 * f, 3 * f + 3), f + 1
        K[rows, L.eta0] = gains.K_eta0[f]
        K[rows, L.eta0_rate] = gains.K_eta0dot[f]
        K[rows, L.cable(i)] = gains.K_xi[f]
        K[rows, L.cable_rate(i)] = gains.K_xidot[f]
    return K


def gains_from_matrix(K, n):
    """FollowerGains (N/rad, N s/rad) read off follower rows on z (follower_matrix's inverse)."""
    L = MinimalLayout(n)
    return FollowerGains.from_columns(K, n, L.eta0, L.eta0_rate,
                                      lambda f: L.cable(f + 1), lambda f: L.cable_rate(f + 1))


def follower_pattern(n):
    """Boolean mask of the entries PAC/CAC may use in the follower rows."""
    ones = FollowerGains(K_eta0=[np.ones((3, 3))] * (n - 1), K_eta0dot=[np.ones((3, 3))] * (n - 1),
                         K_xi=[np.ones((3, 2))] * (n - 1), K_xidot=[np.ones((3, 2))] * (n - 1))
    return follower_matrix(ones, n) != 0


def leader_gain(params, leader):
    """K_L (3 x MinimalLayout(n).size; N/m, N s/m): the leader's du_1 = -K_L z (see LeaderModel)."""
    L = MinimalLayout(params.n)
    a = params.arrays()
    m_total = a["m0"] + a["m"].sum()
    w = np.asarray(leader.natural_frequency, float)
    zeta = np.asarray(leader.damping, float)
    if leader.feedback == "leader_position":
        sensed = quad_position_jacobians(params)[0]      # d x_1 / d x
    elif leader.feedback == "payload_position":
        sensed = np.zeros((3, L.nx))
        sensed[:, L.dx0] = np.identity(3)
    else:
        raise ValueError("leader.feedback: expected 'leader_position' or 'payload_position', "
                         f"got {leader.feedback!r}")
    K = np.zeros((3, L.size))
    K[:, L.configuration] = np.diag(m_total * w**2) @ sensed
    K[:, L.rates] = np.diag(2 * zeta * w * m_total) @ sensed
    return K


def full_gain(params, leader, gains):
    """K (3n x MinimalLayout(n).size; N/m, N/rad and per s) with du = -K z: leader, followers."""
    return np.vstack([leader_gain(params, leader), follower_matrix(gains, params.n)])


def baseline_follower_gains(params, settings=None):
    """Hand-tuned PAC/CAC: PD that pushes each follower against its attachment point's
    displacement by the payload's rotation (PAC) and against its own offset from
    above the attachment point (CAC), with stiffness m_eff w^2 and damping 2 zeta w m_eff,
    m_eff = m_i + m0/n. What a careful person would try first; the design must beat it."""
    settings = settings or GainDesignSettings()
    a, n = params.arrays(), params.n
    w, zeta = settings.baseline_frequency, settings.baseline_damping
    from .linearize import HAT_E3_C
    from ..model.linalg import hat
    g = FollowerGains()
    for i in range(1, n):
        m_eff = a["m"][i] + a["m0"] / n
        kp, kd = m_eff * w**2, 2 * zeta * w * m_eff
        # Attachment displacement from eta0 is -hat(rho_i) eta0; quad offset from s_i is
        # -l_i HAT_E3_C s_i. du = -k * displacement, and du = -K z, so K = k * (d disp/d z).
        g.K_eta0.append((-kp * hat(a["rho"][i])).tolist())
        g.K_eta0dot.append((-kd * hat(a["rho"][i])).tolist())
        g.K_xi.append((-kp * a["l"][i] * HAT_E3_C).tolist())
        g.K_xidot.append((-kd * a["l"][i] * HAT_E3_C).tolist())
    return g


def lqr_weights(params, settings):
    """Q (on z) and R (on du) by Bryson's rule from the acceptable values in settings."""
    n = params.n
    L = MinimalLayout(n)
    q = np.zeros(L.size)
    q[L.dx0] = settings.position ** -2
    q[L.eta0] = settings.payload_attitude ** -2
    q[L.s] = settings.cable_angle ** -2
    q[L.dx0_rate] = settings.velocity ** -2
    q[L.eta0_rate] = settings.angular_rate ** -2
    q[L.s_rate] = settings.angular_rate ** -2
    R = np.identity(3 * n) * settings.thrust ** -2
    return np.diag(q), R


@dataclass
class DesignResult:
    """Gains plus what the design did, for reports and tests."""

    gains: FollowerGains
    cost: float
    initial_cost: float
    initialisation: str
    iterations: int
    spectral_abscissa: float       # of the design closed loop on the controllable subspace
    decay_rate: float = 0.0        # the guaranteed decay rate the cost was weighted with, 1/s


def _cost_and_grad(K_f, ctx):
    """LQR cost of u = -K_f C x and its gradient (inf, None when not stable).

    One real Schur form A_cl = U T U^T serves the stability test (the real parts
    of the eigenvalues are T's diagonal) and both Lyapunov equations
    A_cl^T P + P A_cl + Q_K = 0 and A_cl L + L A_cl^T + Sigma = 0, solved with
    LAPACK's triangular Sylvester solver: five times less work than calling
    scipy's Lyapunov solver twice, which matters on the full loop.
    """
    C, A, B, Q, R, Sigma = ctx
    Kp = K_f @ C
    Acl = A - B @ Kp
    T, U = scipy.linalg.schur(Acl, output="real")
    if np.max(np.diag(T)) >= -1e-9:
        return np.inf, None
    Qk = Q + Kp.T @ R @ Kp
    X, scale, info = _trsyl(T, T, -(U.T @ Qk @ U), trana="T", tranb="N")
    Y, scale2, info2 = _trsyl(T, T, -(U.T @ Sigma @ U), trana="N", tranb="T")
    if info < 0 or info2 < 0:
        return np.inf, None
    P = U @ (X / scale) @ U.T
    L = U @ (Y / scale2) @ U.T
    cost = float(np.trace(P @ Sigma))
    grad = 2.0 * (R @ Kp - B.T @ P) @ L @ C.T
    return cost, grad


def _lbfgs(fun, x0, max_iterations, memory=10, gtol=1e-8, precondition=None, stop=None,
           settle=0.0):
    """L-BFGS with a backtracking line search that treats an infinite cost as 'too far'.

    scipy's line searches assume a finite cost everywhere; the LQR cost is +inf
    outside the stabilising set, so steps that leave it must simply be shortened.
    fun returns (cost, gradient) or (cost, gradient, info). ``precondition(info)`` gives
    a function applying an approximate inverse Hessian (or None), used in place of the
    scalar initial Hessian and scaled by the latest curvature pair; line searches then
    start from the full step. ``stop(cost, info)`` ends the run early, ``settle`` once
    five iterations lowered the cost by less than that fraction. Without the three the
    iteration is the original one, step for step (the design model's gains rely on it).
    """
    x = np.array(x0, float)
    f, g, *info = fun(x)
    history = [f]
    S, Y = [], []
    it = 0
    for it in range(1, max_iterations + 1):
        q = g.copy()
        alphas = []
        for s_, y_ in reversed(list(zip(S, Y))):
            a_ = (s_ @ q) / (y_ @ s_)
            alphas.append(a_)
            q -= a_ * y_
        apply = precondition(*info) if precondition is not None else None
        if apply is not None:
            q = apply(q)
            if S:
                q *= (S[-1] @ Y[-1]) / (Y[-1] @ apply(Y[-1]))
        elif S:
            q *= (S[-1] @ Y[-1]) / (Y[-1] @ Y[-1])
        for (s_, y_), a_ in zip(zip(S, Y), reversed(alphas)):
            q += s_ * (a_ - (y_ @ q) / (y_ @ s_))
        d = -q
        if g @ d >= 0:               # not a descent direction: restart from steepest descent
            S, Y = [], []
            d = -apply(g) if apply is not None else -g
        t = 1.0 if S or apply is not None else 1.0 / max(np.linalg.norm(g), 1e-300)
        while True:
            f_new, g_new, *info_new = fun(x + t * d)
            if np.isfinite(f_new) and f_new <= f + 1e-4 * t * (g @ d):
                break
            t *= 0.5
            if t < 1e-20:
                return x, f, it
        s_, y_ = t * d, g_new - g
        x, f_old, f, g, info = x + s_, f, f_new, g_new, info_new
        history.append(f)
        if y_ @ s_ > 1e-12 * np.linalg.norm(y_) * np.linalg.norm(s_):
            S.append(s_)
            Y.append(y_)
            if len(S) > memory:
                S.pop(0)
                Y.pop(0)
        if np.linalg.norm(g) <= gtol * max(1.0, abs(f)) or abs(f_old - f) <= 1e-14 * abs(f):
            break
        if stop is not None and stop(f, *info):
            break
        if settle and len(history) > 5 and history[-6] - f <= settle * abs(f):
            break
    return x, f, it


def structured_lqr(A, B, C, Q, R, mask, starts, decay_rate, margin=0.05, max_iterations=2000,
                   what="the loop"):
    """Minimise the LQR cost of u = -K C x over K with zeros outside ``mask``.

    C maps the state x to what K acts on (for state feedback in other coordinates, the
    basis of those coordinates; for PAC/CAC on the full loop, the error outputs).

    A, B, C, Q are restricted to the controllable subspace (x there); ``starts`` is a list
    of (label, K0). The cost is weighted by exp(2 beta t), beta = decay_rate, so the
    optimum decays at least that fast. If no start reaches that, the cost of the
    shifted loop A - BKC - sigma I (finite while the spectral abscissa is below sigma)
    is minimised with sigma lowered each round; when the requested decay is out of
    reach but the loop is stable with ``margin`` to spare, the fastest decay found is
    used instead, and reported. Returns (K, cost, initial_cost, label, iterations,
    abscissa, beta).
    """
    eye = np.identity(A.shape[0])

    def abscissa(K):
        return float(np.max(np.linalg.eigvals(A - B @ K @ C).real))

    def minimise(K, sigma, iterations):
        ctx = (C, A - sigma * eye, B, Q, R, eye)

        def fun(theta):
            Kf = np.zeros(mask.shape)
            Kf[mask] = theta
            J, grad = _cost_and_grad(Kf, ctx)
            return (J, grad[mask]) if np.isfinite(J) else (np.inf, None)

        theta, J, it = _lbfgs(fun, K[mask], iterations)
        Kf = np.zeros(mask.shape)
        Kf[mask] = theta
        return Kf, J, it

    how, K = min(starts, key=lambda c: abscissa(np.where(mask, c[1], 0.0)))
    K = np.where(mask, K, 0.0)
    total = rounds = 0
    beta = float(decay_rate)
    inner = 100
    while abscissa(K) > -beta - margin:
        rounds += 1
        before = abscissa(K)
        if rounds > 60:
            raise RuntimeError(f"structured LQR: could not stabilise {what} (spectral "
                               f"abscissa still {before:.3g} 1/s)")
        K_new, _, it = minimise(K, before + 0.3, inner)
        total += it
        if abscissa(K_new) > before - 1e-3:
            if inner < 1600:          # slow progress: let the optimiser run longer
                inner *= 2
                K = K_new
                continue
            if abscissa(K_new) < -margin:
                # Stable, but the requested decay is out of reach with this leader:
                # settle for the fastest decay found (reported as decay_rate).
                K, beta = K_new, -abscissa(K_new) - margin
                break
            raise RuntimeError(f"structured LQR: stabilising {what} stalled at spectral "
                               f"abscissa {abscissa(K_new):.3g} 1/s")
        K = K_new
    if rounds:
        how += f", stabilised in {rounds} shifted rounds"
    J0, _ = _cost_and_grad(K, (C, A + beta * eye, B, Q, R, eye))
    K, J, it = minimise(K, -beta, max_iterations)
    return K, J, J0, how, total + it, abscissa(K), beta


def design_follower_gains(params, leader=None, settings=None, margin=0.05):
    """Structured LQR for PAC/CAC on the paper's design model; returns a DesignResult.

    The leader's PD is fixed; starts are the full LQR gain projected onto the
    PAC/CAC pattern and the hand-tuned baseline (see structured_lqr).
    """
    leader = leader or LeaderModel()
    settings = settings or GainDesignSettings()
    n = params.n
    if n < 2:
        raise ValueError("design_follower_gains: needs at least one follower (n >= 2)")
    dm = analytic_design_model(params)
    dec = kalman_decomposition(dm.A0, dm.B0, dm.names, params.arrays()["rho"])
    Vc = dec.Vc
    Q, R = lqr_weights(params, settings)
    K_L = leader_gain(params, leader)
    B_L, B_F = dm.B0[:, :3], dm.B0[:, 3:]
    Ac_L = Vc.T @ (dm.A0 - B_L @ K_L) @ Vc      # the leader's PD is fixed
    Bc_F = Vc.T @ B_F
    Qc_L = Vc.T @ (Q + K_L.T @ R[:3, :3] @ K_L) @ Vc
    R_F = R[3:, 3:]
    starts = []
    try:
        P = scipy.linalg.solve_continuous_are(Ac_L, Bc_F, Qc_L, R_F)
        starts.append(("projected full LQR", np.linalg.solve(R_F, Bc_F.T @ P) @ Vc.T))
    except (np.linalg.LinAlgError, ValueError):
        pass
    starts.append(("hand-tuned baseline", follower_matrix(baseline_follower_gains(params, settings), n)))
    K, J, J0, how, iterations, abscissa, beta = structured_lqr(
        Ac_L, Bc_F, Vc, Qc_L, R_F, follower_pattern(n), starts, settings.decay_rate, margin,
        settings.max_iterations, "the design model")
    return DesignResult(gains=gains_from_matrix(K, n), cost=J, initial_cost=J0,
                        initialisation=how, iterations=iterations, spectral_abscissa=abscissa,
                        decay_rate=beta)


def design_closed_loop(params, leader, gains):
    """A_cl = A0 - B0 K of the design model, and its Kalman decomposition."""
    dm = analytic_design_model(params)
    K = full_gain(params, leader, gains)
    dec = kalman_decomposition(dm.A0, dm.B0, dm.names, params.arrays()["rho"])
    return dm.A0 - dm.B0 @ K, dec, dm


def leader_step_response(params, leader, gains, step=(0.5, 0.0, 0.0), duration=10.0, dt=0.005):
    """Linear design-model response to a step in the leader's payload-position target.

    The leader's PD sees dx0 - target; starting at rest at the old target is the
    same as starting at dx0 = -step with the target at 0. Returns times, z(t) and
    the peak angle (rad) of each cable over the run.
    """
    A_cl, dec, dm = design_closed_loop(params, leader, gains)
    L = MinimalLayout(params.n)
    z0 = np.zeros(L.size)
    z0[L.dx0] = -np.asarray(step, float)
    Phi = scipy.linalg.expm(A_cl * dt)
    times = np.arange(0.0, duration + dt / 2, dt)
    Z = np.zeros((len(times), len(z0)))
    Z[0] = z0
    for j in range(1, len(times)):
        Z[j] = Phi @ Z[j - 1]
    cables = Z[:, L.s].reshape(len(times), params.n, 2)
    return times, Z, np.max(np.linalg.norm(cables, axis=2), axis=0)
