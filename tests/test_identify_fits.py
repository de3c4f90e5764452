"""qpdrake.identify against synthetic flights with known answers.

The flights are generated independently of the fitters' models:

- the attitude loops by solve_ivp on the full rigid body (quaternion kinematics, Euler's
  equations with the gyroscopic term, all three axes commanded at once) under the onboard
  PID on Drake's RollPitchYaw of the true attitude, with its integral, anti-windup and
  clamps, a trim moment the integral holds, and the commands held between frames and
  applied a true delay after their send time; the fitter uses one linear small-angle
  axis, discretised exactly;
- the thrust and payload by solve_ivp on a rigid triangle plate hanging from three rigid
  cables below three point-mass quads on prescribed smooth paths, the tensions solved from
  the cables' constraints at every step, the thrust vector from each quad's own equation;
  the fitter sees commands, mocap poses and masses only.

Mocap noise is added with seeded numpy Generators. Coverage is counted over 20 seeds of
noise on one flight: the truth must lie inside the 95 % interval at least 17 times
(P(<= 16 | 20, 0.95) = 1.6 %), and the mean half-width must be 0.7 to 1.6 times 1.96 x
the estimates' spread over the seeds (honest, not merely wide).
"""

import functools

import numpy as np
import pytest
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RollPitchYaw
from scipy.integrate import solve_ivp
from scipy.signal import freqresp, lti
from scipy.spatial.transform import Rotation

from qpdrake.identify import (Estimate, Identification, fit_attitude_axis, fit_cable_lengths,
                              fit_link_delay, fit_mocap_noise, fit_thrust_and_payload,
                              residual_report)
from qpdrake.model.presets import plutox_quad

H = 0.01            # mocap and command rate, s (100 Hz)
SIGMA_P = 0.0005    # mocap position noise, m
SIGMA_TH = 0.005    # mocap attitude noise, rad per axis
SEEDS = range(20)
AXES = ("roll", "pitch", "yaw")


def _rows_cross(a, b):
    """a x b along the last axis, broadcasting (np.cross's axis handling costs more here)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], -1)


def _coverage(values, lows, highs, truth):
    """(times the truth is inside, mean half-width / (1.96 x spread of the estimates)).
    Inside counts only with 1 % of the half-width to spare, so that no verdict hangs on
    the last digits of a fit (a count that passes this passes the plain count too)."""
    values, lows, highs = map(np.asarray, (values, lows, highs))
    spare = 0.01 * (highs - lows) / 2
    inside = int(np.sum((lows + spare <= truth) & (truth <= highs - spare)))
    return inside, float(np.mean(highs - lows) / 2 / (1.96 * np.std(values, ddof=1)))


def _noisy_quats(quats, rng, sigma=SIGMA_TH):
    """Quaternions [w, x, y, z] (..., 4) turned by a random body rotation, sigma rad per axis."""
    flat = np.asarray(quats).reshape(-1, 4)
    R = Rotation.from_quat(flat[:, [1, 2, 3, 0]]) * Rotation.from_rotvec(
        rng.normal(0.0, sigma, (len(flat), 3)))
    return R.as_quat()[:, [3, 0, 1, 2]].reshape(np.shape(quats))


# --- the attitude flight ---------------------------------------------------------------

QUAD = plutox_quad()
J = np.diag(QUAD.inertia)
GAINS = QUAD.attitude_pid
KP, KI, KD = (np.array(v) for v in (GAINS.kp, GAINS.ki, GAINS.kd))
LIMIT, MMAX = np.array(GAINS.integral_limit), np.array(QUAD.max_moment)
S_TRUE = np.array([0.85, 1.10, 0.90])        # roll, pitch, yaw gain scales
TAU_TRUE = 0.0237                            # command delay, s: not a whole frame
TRIM = np.array([2e-4, -1.5e-4, 1e-4])       # a constant disturbance moment, N m


def _attitude_commands(duration, amplitude=np.deg2rad(5.0)):
    """Roll and pitch doublets (0.3 s each way, every 2 s, a second apart) and yaw steps
    of 10 deg every 3 s: [roll_d, pitch_d, yaw_d] per frame, rad."""
    t = np.arange(0.0, duration, H)

    def doublet(phase):
        up, down = (0.5 <= phase) & (phase < 0.8), (0.8 <= phase) & (phase < 1.1)
        return amplitude * (up * 1.0 - down)

    yaw = np.where(t > 0.5, np.deg2rad(5.0) * (2 * ((t // 3.0) % 2) - 1), 0.0)
    return t, np.column_stack([doublet(t % 2.0), doublet((t + 1.0) % 2.0), yaw])


def _attitude_rhs(t, x, cmd, scale):
    q, Om, integ = x[:4], x[4:7], x[7:]
    e = cmd - RollPitchYaw(Quaternion(q / np.sqrt(q @ q))).vector()
    e[2] = (e[2] + np.pi) % (2 * np.pi) - np.pi
    dinteg = e * ~(((integ >= LIMIT) & (e > 0)) | ((integ <= -LIMIT) & (e < 0)))
    M = np.clip(scale * (KP * e + KI * np.clip(integ, -LIMIT, LIMIT) - KD * Om), -MMAX, MMAX)
    out = np.empty(10)
    out[0] = -0.5 * (q[1:] @ Om)
    out[1:4] = 0.5 * (q[0] * Om + _rows_cross(q[1:], Om))
    out[4:7] = (M + TRIM - _rows_cross(Om, J * Om)) / J
    out[7:] = dinteg
    return out


@functools.cache
def attitude_flight(duration=30.0, amplitude=np.deg2rad(5.0)):
    """(t, commands (k, 3), true states (k, 10): quaternion, body rates (rad/s), integrals
    (rad s)): command k is sent at t_k and acts from t_k + TAU_TRUE to t_{k+1} + TAU_TRUE;
    the integral starts holding the trim."""
    t, cmd = _attitude_commands(duration, amplitude)
    x = np.zeros(10)
    x[0] = 1.0
    x[7:] = -TRIM / (S_TRUE * KI)
    states = np.empty((len(t), 10))
    change = np.flatnonzero(np.any(np.diff(cmd, axis=0) != 0, axis=1)) + 1
    edges = np.concatenate([[0.0], t[change] + TAU_TRUE, [t[-1] + 1e-9]])
    held = cmd[np.concatenate([[0], change])]
    for k in range(len(edges) - 1):
        sol = solve_ivp(_attitude_rhs, (edges[k], edges[k + 1]), x, method="DOP853",
                        rtol=1e-10, atol=1e-12, dense_output=True, args=(held[k], S_TRUE))
        inside = (t >= edges[k]) & (t < edges[k + 1])
        if inside.any():
            states[inside] = sol.sol(t[inside]).T
        x = sol.y[:, -1]
    return t, cmd, states


def measured_angles(states, seed):
    """Roll, pitch, yaw (k, 3) of the mocap's noisy attitudes, rad."""
    noisy = _noisy_quats(states[:, :4], np.random.default_rng(seed))
    return np.array([RollPitchYaw(Quaternion(q)).vector() for q in noisy])


def fit_axis(a, t, cmd, angles, **kw):
    return fit_attitude_axis(t, cmd[:, a], angles[:, a], J[a], KP[a], KI[a], KD[a],
                             LIMIT[a], MMAX[a], axis=AXES[a], **kw)


def _closed_loop_truth(a):
    """(bandwidth Hz, damping) of the true closed loop, by scipy.signal's frequency response."""
    s = S_TRUE[a]
    den = [J[a], s * KD[a], s * KP[a], s * KI[a]]
    w = np.geomspace(0.1, 1000.0, 200001)
    _, resp = freqresp(lti([s * KP[a], s * KI[a]], den), w)
    cut = np.flatnonzero(np.abs(resp) < 1 / np.sqrt(2))[0]
    poles = lti([1.0], den).poles
    fast = poles[np.argsort(np.abs(poles))[1:]]
    wn = np.sqrt(np.real(np.prod(fast)))
    return w[cut] / (2 * np.pi), -np.real(np.sum(fast)) / (2 * wn)


@functools.cache
def attitude_fits(seed):
    t, cmd, states = attitude_flight()
    angles = measured_angles(states, seed)
    return [fit_axis(a, t, cmd, angles) for a in range(3)]


def test_attitude_fit_recovers_gain_scale_and_delay_with_useful_intervals():
    # One seed (0, whose largest error is 1.4 std): the 20-seed test says how often the
    # truth is inside; here, that it is and that the intervals are narrow enough to use.
    t, cmd, states = attitude_flight()
    angles = measured_angles(states, 0)
    for a in range(3):
        fit = fit_axis(a, t, cmd, angles, delay_interval="profile")
        s, tau = fit.gain_scale, fit.delay
        assert s.contains(S_TRUE[a]), (AXES[a], s)
        assert tau.contains(TAU_TRUE), (AXES[a], tau)
        # Useful: the gain scale's interval narrower than 10 % of it, the delay's than 5 ms.
        assert s.high - s.low < 0.10 * s.value, s
        assert tau.high - tau.low < 0.005, tau
        # The residual is the mocap's noise and nothing else (no model error left).
        assert fit.residual_rms == pytest.approx(SIGMA_TH, rel=0.05)
        # The residual is smooth in tau: the profile likelihood agrees with Gauss-Newton.
        assert fit.delay_profile.low == pytest.approx(tau.low, abs=0.1 * tau.half_width)
        assert fit.delay_profile.high == pytest.approx(tau.high, abs=0.1 * tau.half_width)
        bandwidth, damping = _closed_loop_truth(a)
        assert fit.bandwidth.contains(bandwidth) and fit.damping.contains(damping), \
            (fit.bandwidth, bandwidth, fit.damping, damping)
        assert fit.warnings == []


def test_attitude_fit_starts_inside_a_doublet():
    # The window opens mid-doublet: the drone's angle, rate and integral there are unknown
    # and fitted alongside s and tau (the integral as the model holds it: the trim moment
    # the true integral balances is folded in, I + trim / (s ki)).
    t, cmd, states = attitude_flight()
    angles = measured_angles(states, 0)
    rows = t >= 0.9
    first = states[rows][0]
    rpy = RollPitchYaw(Quaternion(first[:4])).vector()
    for a in range(3):
        fit = fit_axis(a, t[rows], cmd[rows], angles[rows])
        assert fit.gain_scale.contains(S_TRUE[a]) and fit.delay.contains(TAU_TRUE), \
            (fit.gain_scale, fit.delay)
        truth = [rpy[a], first[4 + a], first[7 + a] + TRIM[a] / (S_TRUE[a] * KI[a])]
        assert np.all(np.abs(fit.initial_state - truth) < 3 * fit.initial_state_std), \
            (AXES[a], fit.initial_state, fit.initial_state_std, truth)


def test_attitude_intervals_cover_the_truth_over_20_seeds():
    fits = [attitude_fits(seed) for seed in SEEDS]
    for a in range(3):
        for what, truth in [("gain_scale", S_TRUE[a]), ("delay", TAU_TRUE)]:
            est = [getattr(f[a], what) for f in fits]
            inside, ratio = _coverage([e.value for e in est], [e.low for e in est],
                                      [e.high for e in est], truth)
            assert inside >= 17, (AXES[a], what, inside)
            assert 0.7 < ratio < 1.6, (AXES[a], what, ratio)


def test_link_delay_pools_the_axes():
    fits = attitude_fits(0)
    delay = fit_link_delay(fits)
    assert delay.contains(TAU_TRUE), delay
    assert delay.std < min(f.delay.std for f in fits)


def test_attitude_fit_refuses_a_response_the_clamps_shaped():
    # 20 deg doublets ask kp e = 0.014 N m of a 0.011 N m clamp.
    t, cmd, states = attitude_flight(duration=6.0, amplitude=np.deg2rad(20.0))
    with pytest.raises(ValueError, match="max_moment"):
        fit_axis(0, t, cmd, measured_angles(states, 0))


# --- the payload flight ----------------------------------------------------------------

G = 9.81
E3 = np.array([0.0, 0.0, 1.0])
K_TRUE = np.array([0.92, 1.05, 0.98])        # motors' thrust per newton commanded


class TriangleRig:
    """A triangle plate (side 0.6 m, 23 g) on three 0.5 m cables below three 52 g point-mass
    quads on prescribed paths: hover at a splay, plus slow sways starting from rest."""

    def __init__(self, splay_deg, sway, seed=1, m0=0.023, side=0.6, length=0.5):
        n = 3
        self.n, self.m0, self.l = n, m0, length
        r = side / np.sqrt(3)
        ang = 2 * np.pi * np.arange(n) / n
        radial = np.column_stack([np.cos(ang), np.sin(ang), np.zeros(n)])
        self.rho = r * radial
        jz = m0 * r**2 * (1 + 2 * np.cos(np.pi / n) ** 2) / 6
        self.J0 = np.diag([0.5 * jz, 0.5 * jz, jz]) + np.diag([1, 1, 0]) * m0 * 0.003**2 / 12
        self.J0i = np.linalg.inv(self.J0)
        self.mq = np.full(n, 0.052)
        b = np.deg2rad(splay_deg)
        self.hover = self.rho + length * (np.sin(b) * radial + np.cos(b) * E3)
        rng = np.random.default_rng(seed)
        self.amp = sway * rng.normal(size=(n, 3)) * [1.0, 1.0, 0.5]
        self.w = 2 * np.pi / rng.uniform(3.0, 8.0, (n, 3))

    def quads(self, t):
        """Quad positions, velocities, accelerations (n, 3) at t: at rest at t = 0."""
        c, s = np.cos(self.w * t), np.sin(self.w * t)
        return self.hover + self.amp * (1 - c), self.amp * self.w * s, self.amp * self.w**2 * c

    def tensions(self, t, y):
        """Cable tensions (k, n), N, for states y (k, 13) at times t (k,), holding
        |x0 + R0 r_i - x_i| = l (with Baumgarte's stabilisation), and the kinematics
        they were solved with: cable directions u (k, n, 3), R0, world rates, Jw^-1,
        the gyroscopic acceleration, world attachment offsets."""
        x0, v0, W = y[:, :3], y[:, 3:6], y[:, 10:13]
        R0 = Rotation.from_quat(y[:, [7, 8, 9, 6]]).as_matrix()
        Jwi = R0 @ self.J0i @ np.swapaxes(R0, 1, 2)
        om = np.einsum("kab,kb->ka", R0, W)
        xq, vq, aq = self.quads(t[:, None, None])
        rw = np.einsum("kab,nb->kna", R0, self.rho)
        d = x0[:, None] + rw - xq
        dd = v0[:, None] + _rows_cross(om[:, None], rw) - vq
        u = d / np.linalg.norm(d, axis=2, keepdims=True)
        gyro = -np.einsum("kab,kb->ka", Jwi,
                          _rows_cross(om, np.einsum("kab,bc,kc->ka", R0, self.J0, W)))
        # Angular acceleration per newton of cable j: Jw^-1 (r_j x -u_j).
        alpha = np.einsum("kab,kjb->kja", Jwi, _rows_cross(rw, -u))
        # d_i . (a0 + alpha_j x r_i) per unit T_j, with d . (alpha x r) = alpha . (r x d).
        A = -np.einsum("kia,kja->kij", d, u) / self.m0 + np.einsum(
            "kia,kja->kij", _rows_cross(rw, d), alpha)
        rest = (-G * E3 + _rows_cross(gyro[:, None], rw)
                + _rows_cross(om[:, None], _rows_cross(om[:, None], rw)) - aq)
        k = 20.0
        b = -(np.sum(d * rest, 2) + np.sum(dd * dd, 2) + 2 * k * np.sum(d * dd, 2)
              + 0.5 * k * k * (np.sum(d * d, 2) - self.l**2))
        return np.linalg.solve(A, b[..., None])[..., 0], u, R0, Jwi, gyro, rw

    def rhs(self, t, y):
        T, u, R0, Jwi, gyro, rw = self.tensions(np.array([t]), y[None])
        pull = -T[0, :, None] * u[0]
        out = np.empty(13)
        out[:3] = y[3:6]
        out[3:6] = pull.sum(0) / self.m0 - G * E3
        W, q = y[10:13], y[6:10]
        out[6] = -0.5 * (q[1:] @ W)
        out[7:10] = 0.5 * (q[0] * W + _rows_cross(q[1:], W))
        out[10:13] = R0[0].T @ (Jwi[0] @ _rows_cross(rw[0], pull).sum(0) + gyro[0])
        return out

    def thrust(self, t, y):
        """Each quad's true thrust vector m_i (a_i + g e3) - T_i u_i, N, (k, n, 3)."""
        T, u, *_ = self.tensions(t, y)
        return self.mq[:, None] * (self.quads(t[:, None, None])[2] + G * E3) - T[..., None] * u

    def fly(self, duration):
        """The flight sampled at 100 Hz: times, payload position and quaternion, quad
        positions, quaternions (zero yaw, body z along the thrust), thrust magnitudes
        (the command on row j is the thrust in the middle of its frame, as the fitter
        reads a held command), tensions."""
        t = np.arange(0.0, duration, H)
        y0 = np.zeros(13)
        y0[6] = 1.0
        # LSODA for the sways (a stiff tilt mode of the plate on rigid cables); at rest its
        # stiffness switch dithers, and an explicit method takes a few long steps.
        sol = solve_ivp(self.rhs, (0.0, duration), y0, method="LSODA" if self.amp.any() else
                        "DOP853", rtol=1e-8, atol=1e-10, dense_output=True)
        Y = sol.sol(t).T
        force = self.thrust(t, Y)
        middle = np.linalg.norm(self.thrust(t + H / 2, sol.sol(t + H / 2).T), axis=2)
        b3 = force / np.linalg.norm(force, axis=2, keepdims=True)
        tilt = np.cross(E3, b3)
        sin = np.linalg.norm(tilt, axis=2, keepdims=True)
        rotvec = tilt / np.maximum(sin, 1e-300) * np.arctan2(sin, b3[..., 2:3])
        quats = Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_quat()[:, [3, 0, 1, 2]]
        quat0 = Y[:, 6:10] / np.linalg.norm(Y[:, 6:10], axis=1)[:, None]
        return dict(t=t, x0=Y[:, :3], quat0=quat0,
                    xq=self.quads(t[:, None, None])[0], quatq=quats.reshape(len(t), 3, 4),
                    thrust=middle, tension=self.tensions(t, Y)[0])


@functools.cache
def payload_flight(splay_deg=25.0, sway=0.03, duration=30.0):
    rig = TriangleRig(splay_deg, sway)
    return rig, rig.fly(duration)


def measured(flight, seed):
    """The flight as the mocap sees it: positions + SIGMA_P, attitudes turned by SIGMA_TH."""
    rng = np.random.default_rng(seed)
    return dict(t=flight["t"], x0=flight["x0"] + rng.normal(0, SIGMA_P, flight["x0"].shape),
                quat0=_noisy_quats(flight["quat0"], rng),
                xq=flight["xq"] + rng.normal(0, SIGMA_P, flight["xq"].shape),
                quatq=_noisy_quats(flight["quatq"], rng))


def fit_thrust(rig, flight, seed, k=K_TRUE, **kw):
    m = measured(flight, seed)
    return fit_thrust_and_payload(m["t"], flight["thrust"] / k, m["xq"], m["quatq"], m["x0"],
                                  m["quat0"], rig.rho, rig.mq, **kw)


def test_thrust_and_payload_fit_recovers_truth_with_useful_intervals():
    rig, flight = payload_flight()
    fit = fit_thrust(rig, flight, 0)
    for k, est in zip(K_TRUE, fit.thrust_scale):
        assert est.contains(k), est
        assert est.half_width < 0.002, est               # +-0.2 % from 30 s
    assert fit.payload_mass.contains(rig.m0), fit.payload_mass
    assert fit.payload_mass.half_width < 0.0005, fit.payload_mass   # +-0.5 g of 23 g
    assert fit.instrument_strength.min() > 100 and fit.warnings == []
    # The residuals are the mocap's noise through the filters: centred on zero.
    assert abs(fit.perpendicular.mean()) < 3 * fit.perpendicular.std() / np.sqrt(fit.blocks)


def test_thrust_and_payload_intervals_cover_the_truth_over_20_seeds():
    rig, flight = payload_flight()
    for common in (False, True):
        # The common scale's truth: every quad's motors alike.
        k = np.full(3, 0.95) if common else K_TRUE
        fits = [fit_thrust(rig, flight, seed, k=k, common_scale=common) for seed in SEEDS]
        truths = ([0.95] if common else list(K_TRUE)) + [rig.m0]
        for j, truth in enumerate(truths):
            est = [f.estimates[j] for f in fits]
            inside, ratio = _coverage([e.value for e in est], [e.low for e in est],
                                      [e.high for e in est], truth)
            assert inside >= 17, (common, est[0].name, inside)
            assert 0.7 < ratio < 1.6, (common, est[0].name, ratio)


def test_cables_along_the_thrust_give_wide_intervals_not_tight_wrong_ones():
    # Vertical cables in a still hover: the thrust is along every cable, so the
    # perpendicular equations hold for any k. Least squares on the noisy regressor answers
    # 0.27 [0.13, 0.40] for quad 0 here (the noises' mix, between 0 and m g / (m g + T)).
    rig, flight = payload_flight(splay_deg=0.0, sway=0.0)
    for seed in range(5):
        for common in (False, True):
            k = np.full(3, 0.95) if common else K_TRUE
            fit = fit_thrust(rig, flight, seed, k=k, common_scale=common)
            for truth, est in zip(k, fit.thrust_scale):
                assert est.contains(truth), est
                assert est.half_width > 0.5, est
            assert fit.payload_mass.contains(rig.m0), fit.payload_mass
            assert fit.payload_mass.half_width > 0.5 * rig.m0, fit.payload_mass
            assert fit.instrument_strength.min() < 10 and "weak information" in fit.warnings[0]


# --- cables and mocap noise -------------------------------------------------------------

def test_cable_lengths_recover_truth_and_cover_it_over_20_seeds():
    rig, flight = payload_flight()
    fits = []
    for seed in SEEDS:
        m = measured(flight, seed)
        fits.append(fit_cable_lengths(m["x0"], m["quat0"], m["xq"], rig.rho, t=m["t"],
                                      attitude_noise=SIGMA_TH))
    for i in range(3):
        est = [f.lengths[i] for f in fits]
        assert est[0].contains(rig.l) and est[0].half_width < 1e-4, est[0]   # +-0.1 mm
        inside, ratio = _coverage([e.value for e in est], [e.low for e in est],
                                  [e.high for e in est], rig.l)
        assert inside >= 17 and 0.7 < ratio < 1.6, (i, inside, ratio)


def test_cable_lengths_use_only_the_taut_rows():
    rig, flight = payload_flight()
    m = measured(flight, 0)
    xq = m["xq"].copy()
    # Quad 1 drops 10 cm towards the payload for 8 s: its cable is slack there.
    slack = (m["t"] > 10.0) & (m["t"] < 18.0)
    xq[slack, 1, 2] -= 0.10
    taut = np.ones((len(m["t"]), 3), bool)
    taut[slack, 1] = False
    fit = fit_cable_lengths(m["x0"], m["quat0"], xq, rig.rho, taut, t=m["t"])
    assert all(e.contains(rig.l) for e in fit.lengths), fit.lengths
    assert np.all(np.isnan(fit.residual[slack, 1]))
    assert fit.blocks[1] < fit.blocks[0]


def test_mocap_noise_recovers_sigma_and_covers_it_over_20_seeds():
    rig, flight = payload_flight()
    t, cmd, states = attitude_flight()
    positions, angles = [], []
    for seed in SEEDS:
        positions.append(fit_mocap_noise(flight["t"], measured(flight, seed)["xq"]))
        angles.append(fit_mocap_noise(t, np.unwrap(measured_angles(states, seed), axis=0),
                                      name="attitude_noise", unit="rad"))
    for fits, truth in [(positions, SIGMA_P), (angles, SIGMA_TH)]:
        est = [f.sigma for f in fits]
        assert est[0].contains(truth) and est[0].half_width < 0.03 * truth, est[0]
        inside, ratio = _coverage([e.value for e in est], [e.low for e in est],
                                  [e.high for e in est], truth)
        assert inside >= 17 and 0.7 < ratio < 1.6, (est[0].name, inside, ratio)


def test_mocap_noise_splits_the_record_at_gaps():
    rng = np.random.default_rng(3)
    t = np.concatenate([np.arange(0, 10, H), np.arange(20, 30, H)])
    # A 1 m jump across the gap would dominate a difference taken across it.
    x = rng.normal(0, SIGMA_P, (len(t), 3)) + (t > 15)[:, None]
    fit = fit_mocap_noise(t, x)
    assert fit.sigma.contains(SIGMA_P), fit.sigma


# --- the result types ----------------------------------------------------------------

def test_identification_collects_every_fit_and_its_residuals():
    rig, flight = payload_flight()
    m = measured(flight, 0)
    fits = [*attitude_fits(0), fit_thrust(rig, flight, 0),
            fit_cable_lengths(m["x0"], m["quat0"], m["xq"], rig.rho, t=m["t"]),
            fit_mocap_noise(m["t"], m["xq"])]
    ident = Identification.collect(*fits)
    assert ident["roll.gain_scale"] is attitude_fits(0)[0].gain_scale
    assert {"yaw.delay", "quad[2].thrust_scale", "payload_mass", "cable[0].length",
            "position_noise"} <= set(ident.names())
    report = residual_report(*fits)
    assert {"roll.angle", "quad[0].perpendicular_force", "payload.momentum",
            "cable[2].length", "position_noise"} <= set(report)
    for t, r in report.values():
        assert len(t) == len(r)
    with pytest.raises(ValueError, match="twice"):
        ident.add(fits[0])
    e = Estimate.normal("x", 2.0, 0.5, "m")
    assert (e.low, e.high) == pytest.approx((2.0 - 0.98, 2.0 + 0.98), abs=1e-3)
