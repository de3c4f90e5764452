"""The onboard attitude loop of one axis, identified from a flight: the gain scale s the
firmware really applies to the nominal (kp, ki, kd) and the pure delay tau from the
logged send time of a command to the motion it causes (the link, the firmware's compute,
and the mocap's own latency when its stamps are arrival times: they are one delay here).

The fit is output error: the axis is simulated from the logged commands, shifted by tau
and held between frames, and compared with the measured angle. The model is the
small-angle single axis J phi'' = M, M = s (kp e + ki int(e) - kd phi'), e = cmd - phi:

- the gyroscopic term Omega x J Omega and the Euler-angle kinematics couple the axes
  only at second order in the rates and angles (a few per cent of kp e at the peaks of
  5 deg doublets at the PlutoX's 25 rad/s, nothing on average: the tests' full rigid-body
  flights, all axes excited at once, leave s and tau unbiased), and the cable exerts no
  moment on the quad (it attaches at the centre of mass), so one axis is one linear system;
- linear and time-invariant, it has an exact discretisation (matrix exponential) with
  the fractional delay inside the ZOH interval, so a fit of thousands of samples costs
  a few IIR filters (scipy.signal.lfilter) per evaluation, and the sampled output is a
  smooth function of tau (the response to a step starts with zero slope), which lets
  Gauss-Newton treat tau like any other parameter;
- a constant disturbance moment (centre-of-mass offset, motor imbalance) is the same
  system with the integral shifted by d / (s ki): the nuisance initial integral absorbs
  it, along with the initial angle and rate.

The clamps (integral_limit, max_moment) are not modelled: small doublets keep clear of
them, and the fit refuses data whose fitted moment would exceed max_moment.
"""

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm
from scipy.optimize import brentq, least_squares, minimize_scalar
from scipy.signal import lfilter
from scipy.stats import chi2
from threadpoolctl import threadpool_limits

from .estimate import Estimate, ResidualSeries, Z95, long_run_covariance, uniform_step

AXES = ("roll", "pitch", "yaw")
# Nonlinear unknowns (s, tau) first, then the nuisance initial state (phi0 rad,
# rate0 rad/s, integral0 rad s).
_NUISANCE = 3


@dataclass
class AttitudeFit:
    """One axis's onboard loop as identified."""

    axis: str                # "roll", "pitch" or "yaw"
    gain_scale: Estimate     # s: true gains / nominal (kp, ki, kd), no unit
    delay: Estimate          # tau: logged command time to its effect, s
    bandwidth: Estimate      # -3 dB frequency of the fitted closed loop cmd -> angle, Hz
    damping: Estimate        # damping ratio of its fast pole pair, no unit
    initial_state: np.ndarray  # fitted [angle (rad), rate (rad/s), integral (rad s)] at t[0]
    initial_state_std: np.ndarray  # their standard errors, same units
    residual_rms: float      # RMS of measured minus fitted angle, rad
    peak_moment: float       # largest |net moment| along the fitted response, N m
    t: np.ndarray            # sample times, s
    fitted: np.ndarray       # the fitted model's angle at t, rad
    residual: np.ndarray     # measured minus fitted angle, rad
    delay_profile: Estimate = None  # tau with its profile-likelihood interval (if asked)
    warnings: list = field(default_factory=list)  # what the caller should know, in words

    @property
    def estimates(self):
        """The estimates in report order."""
        out = [self.gain_scale, self.delay, self.bandwidth, self.damping]
        return out + ([self.delay_profile] if self.delay_profile is not None else [])

    @property
    def residuals(self):
        """The angle residual series."""
        return [ResidualSeries(f"{self.axis}.angle", self.t, self.residual, "rad")]


class _Axis:
    """The discretised single-axis loop for one set of data (commands on a uniform grid)."""

    def __init__(self, h, cmd, J, kp, ki, kd):
        self.h, self.cmd, self.n = h, cmd, len(cmd)
        self.J, self.kp, self.ki, self.kd = J, kp, ki, kd
        self.C = np.array([[1.0, 0.0, 0.0]])

    def matrices(self, s):
        """Continuous A (3x3), B (3,) of the state [angle, rate, integral]."""
        a = s / self.J
        A = np.array([[0.0, 1.0, 0.0],
                      [-a * self.kp, -a * self.kd, a * self.ki],
                      [-1.0, 0.0, 0.0]])
        return A, np.array([0.0, a * self.kp, 1.0])

    def discrete(self, s, tau):
        """Phi, Gamma_new, Gamma_old and the whole-frame shift d for delay tau (s): over
        [t_j, t_j + h) the drone holds command j-d-1 for the first delta = tau - d h
        seconds and command j-d after, so x_{j+1} = Phi x_j + G_old c_{j-d-1} + G_new c_{j-d}."""
        A, B = self.matrices(s)
        d = int(np.floor(tau / self.h))
        delta = tau - d * self.h
        M = np.zeros((4, 4))
        M[:3, :3], M[:3, 3] = A, B
        full = expm(M * self.h)
        # Gamma(T) = int_0^T e^(A r) dr B: the input held over the last T of the frame.
        late = expm(M * (self.h - delta))[:3, 3]
        return full[:3, :3], late, full[:3, 3] - late, d

    def shifted(self, d):
        """Commands k - d and k - d - 1 for each row k (the first command before the log)."""
        idx = np.arange(self.n) - d
        return self.cmd[np.clip(idx, 0, None)], self.cmd[np.clip(idx - 1, 0, None)]

    def responses(self, s, tau, C=None):
        """(forced (r, n), free (r, n, 3)) responses of the outputs C x (r rows of C,
        default the angle): the forced one from rest at row 0 under the delayed commands,
        the free one per unit initial state [angle, rate, integral] at row 0."""
        C = self.C if C is None else C
        Phi, g_new, g_old, d = self.discrete(s, tau)
        new, old = self.shifted(d)
        inputs = np.column_stack([g_new, g_old, np.eye(3)])
        # C (zI - Phi)^-1 B for all five inputs at once: adj(zI - Phi) = z^2 I + z (Phi +
        # a1 I) + (Phi^2 + a1 Phi + a2 I) for det(zI - Phi) = z^3 + a1 z^2 + a2 z + a3
        # (Cayley-Hamilton); scipy's ss2tf does one input per call, 20 times slower here.
        den = np.poly(Phi)
        P1 = Phi + den[1] * np.eye(3)
        P2 = Phi @ P1 + den[2] * np.eye(3)
        num = np.stack([np.zeros((len(C), 5)), C @ inputs, C @ P1 @ inputs, C @ P2 @ inputs], -1)
        # x_0 = e_k is the response to a unit input one row before row 0.
        impulse = np.zeros(self.n + 1)
        impulse[0] = 1.0
        forced = np.zeros((len(C), self.n))
        free = np.empty((len(C), self.n, 3))
        for r in range(len(C)):
            forced[r] = lfilter(num[r, 0], den, new) + lfilter(num[r, 1], den, old)
            for k in range(3):
                free[r, :, k] = lfilter(num[r, 2 + k], den, impulse)[1:]
        return forced, free


def _fit_nuisance(axis, y, s, tau):
    """Best initial state (linear least squares) for (s, tau); returns (residual, x0)."""
    forced, free = axis.responses(s, tau)
    x0, *_ = np.linalg.lstsq(free[0], y - forced[0], rcond=None)
    return y - forced[0] - free[0] @ x0, x0


def _closed_loop(s, J, kp, ki, kd):
    """(bandwidth Hz, damping) of the loop cmd -> angle,
    (s kp p + s ki) / (J p^3 + s kd p^2 + s kp p + s ki)."""
    den = np.array([J, s * kd, s * kp, s * ki])
    num = np.array([s * kp, s * ki])
    roots = np.roots(den)
    # The slow real root is the integral's; the other two are the loop's fast pair.
    real = np.flatnonzero(np.abs(roots.imag) < 1e-9 * np.abs(roots))
    slow = real[np.argmin(np.abs(roots[real]))] if len(real) else None
    pair = np.delete(roots, slow) if slow is not None else roots[:2]
    wn = float(np.sqrt(np.real(np.prod(pair))))
    zeta = float(-np.real(np.sum(pair)) / (2.0 * wn))

    def gain2(w):
        jw = 1j * w
        return abs(np.polyval(num, jw) / np.polyval(den, jw)) ** 2 - 0.5

    grid = np.geomspace(1e-3, 1e4, 400)
    above = gain2(grid) > 0
    # The first crossing below -3 dB after the passband (a resonance may rise above 1 first).
    k = int(np.flatnonzero(above[:-1] & ~above[1:])[0])
    return brentq(gain2, grid[k], grid[k + 1]) / (2.0 * np.pi), zeta


# Blocks of the residual's sandwich covariance, s: longer than its bursts (a doublet's edge
# rings for about a tenth of a second).
_HAC_BLOCK_S = 0.5
# Lag-1 autocorrelation of the residual above which it is not white noise (white: about
# 0.03 over the ~1000 rows of a fit, so 0.2 is far outside its scatter).
_WHITE_RHO1 = 0.2


def fit_attitude_axis(t, cmd, angle, J, kp, ki, kd, integral_limit, max_moment, *,
                      axis="roll", max_delay=0.15, delay_interval="wald"):
    """Identify one axis of the onboard attitude PID from a flight segment.

    t: row times, s, uniform (the command's logged send time and the mocap angle's
    stamp share a row); cmd: the commanded angle on each row, rad (held to the next
    row); angle: the measured angle (Drake RollPitchYaw of the mocap attitude), rad;
    J: the axis's moment of inertia, kg m^2; kp (N m/rad), ki (N m/(rad s)), kd
    (N m s/rad): the nominal gains; integral_limit (rad s) and max_moment (N m): the
    clamps, used to warn or refuse; axis: "roll", "pitch" or "yaw" (names the
    estimates); max_delay: the largest delay searched, s; delay_interval: "wald"
    (Gauss-Newton) or "profile" (also the profile-likelihood interval of tau).
    Returns an AttitudeFit.
    """
    # BLAS on one thread: the fit is thousands of 4x4 exponentials, and OpenBLAS's threads
    # make each one a thousand times slower when another process holds the other core.
    with threadpool_limits(limits=1, user_api="blas"):
        return _fit_attitude_axis(t, cmd, angle, J, kp, ki, kd, integral_limit, max_moment,
                                  axis, max_delay, delay_interval)


def _fit_attitude_axis(t, cmd, angle, J, kp, ki, kd, integral_limit, max_moment,
                       axis, max_delay, delay_interval):
    """The fit behind fit_attitude_axis (BLAS already on one thread)."""
    if axis not in AXES:
        raise ValueError(f"axis: expected one of {AXES}, got {axis!r}")
    h = uniform_step(t, "fit_attitude_axis: t")
    t = np.asarray(t, float)
    angle = np.unwrap(np.asarray(angle, float))
    cmd = np.asarray(cmd, float)
    if cmd.shape != t.shape or angle.shape != t.shape:
        raise ValueError(f"fit_attitude_axis: t, cmd, angle must have one shape, got "
                         f"{t.shape}, {cmd.shape}, {angle.shape}")
    # The firmware wraps the yaw error; a command 2 pi k away acts the same, so bring
    # each command next to the (unwrapped) angle and the linear model sees the true error.
    cmd = cmd + 2.0 * np.pi * np.round((angle - cmd) / (2.0 * np.pi))
    model = _Axis(h, cmd, float(J), float(kp), float(ki), float(kd))

    def projected(p):
        return _fit_nuisance(model, angle, p[0], p[1])[0]

    # Coarse grid first: the residual in tau has side minima half an oscillation apart.
    taus = np.arange(0.0, max_delay + 1e-12, h)
    scales = np.geomspace(0.25, 4.0, 9)
    cost = [[np.sum(projected((s, tau)) ** 2) for tau in taus] for s in scales]
    i, j = np.unravel_index(np.argmin(cost), np.shape(cost))
    sol = least_squares(projected, [scales[i], taus[j]], bounds=([0.02, 0.0], [50.0, max_delay]),
                        x_scale=[0.1, h], diff_step=[1e-6, 1e-6], xtol=1e-12, ftol=1e-12)
    s, tau = sol.x
    residual, x0 = _fit_nuisance(model, angle, s, tau)
    N, p = len(angle), 2 + _NUISANCE
    sigma2 = float(residual @ residual) / (N - p)

    # Gauss-Newton covariance sigma^2 (J^T J)^-1 over all five unknowns, so the nuisance
    # initial state's correlation with s and tau widens their intervals as it should.
    def full(q):
        forced, free = model.responses(q[0], q[1])
        return forced[0] + free[0] @ q[2:]

    q = np.concatenate([[s, tau], x0])
    steps = np.array([1e-5 * max(s, 1.0), 1e-6] + [0.0] * _NUISANCE)
    jac = np.empty((N, p))
    for k in range(2):
        dq = np.zeros(p)
        dq[k] = steps[k]
        # Central differences, one-sided at tau's bound (a drone with no delay at all).
        back = q - dq if q[k] >= steps[k] else q
        jac[:, k] = (full(q + dq) - full(back)) / (q + dq - back)[k]
    jac[:, 2:] = model.responses(s, tau)[1][0]
    norms = np.linalg.norm(jac, axis=0)
    inv = np.linalg.inv((jac / norms).T @ (jac / norms)) / np.outer(norms, norms)
    cov = sigma2 * inv
    # A real loop's residual is not white (timing jitter, a model a little off): its
    # errors come in bursts at the doublets' edges. When its lag-1 autocorrelation says so
    # (white noise gives about +-2/sqrt(N)), the sandwich over blocks of _HAC_BLOCK_S
    # (each block's score summed, neighbours' cross terms kept) replaces the white-noise
    # covariance where it is wider.
    B = max(int(round(_HAC_BLOCK_S / h)), 1)
    count = N // B
    rho1 = float(residual[1:] @ residual[:-1] / max(residual @ residual, 1e-300))
    if count > 4 and rho1 > _WHITE_RHO1:
        score = (jac[:count * B] * residual[:count * B, None]).reshape(count, B, p).sum(axis=1)
        hac = inv @ long_run_covariance(score) @ inv.T
        if hac[0, 0] > cov[0, 0]:
            cov = hac
    std_s, std_tau = np.sqrt(cov[0, 0]), np.sqrt(cov[1, 1])
    gain = Estimate.normal(f"{axis}.gain_scale", s, std_s, "1")
    # A delay is never negative: the interval stops at zero (it can only gain coverage).
    delay = Estimate(f"{axis}.delay", tau, max(tau - Z95 * std_tau, 0.0), tau + Z95 * std_tau,
                     "s", std_tau)

    # Bandwidth and damping as functions of s alone: their interval is the range they
    # sweep while s runs over its own (bandwidth need not be monotonic in s: a stiffer
    # loop is also better damped, and the -3 dB point can stand still).
    sweep = np.array([_closed_loop(x, J, kp, ki, kd)
                      for x in np.linspace(max(gain.low, 1e-3 * s), gain.high, 41)])
    ds = 1e-4 * s
    slope = (np.array(_closed_loop(s + ds, J, kp, ki, kd))
             - _closed_loop(s - ds, J, kp, ki, kd)) / (2 * ds)
    centre = _closed_loop(s, J, kp, ki, kd)
    bandwidth, damping = (
        Estimate(f"{axis}.{what}", centre[k], min(sweep[:, k].min(), centre[k]),
                 max(sweep[:, k].max(), centre[k]), unit, abs(slope[k]) * std_s)
        for k, (what, unit) in enumerate([("bandwidth", "Hz"), ("damping", "1")]))

    fitted = angle - residual
    states_forced, states_free = model.responses(s, tau, C=np.eye(3))
    states = states_forced + states_free @ x0
    new, old = model.shifted(model.discrete(s, tau)[3])
    e = new - states[0]
    moment = s * (kp * e + ki * states[2] - kd * states[1])
    peak = float(np.max(np.abs(moment)))
    warnings = []
    if peak > max_moment:
        raise ValueError(f"fit_attitude_axis ({axis}): the fitted response needs a moment of "
                         f"{peak:.3g} N m, above max_moment {max_moment:.3g} N m: the clamp was "
                         f"active and the linear model does not hold; use smaller doublets")
    if np.max(np.abs(states[2])) > integral_limit:
        warnings.append(f"{axis}: the fitted integral reaches {np.max(np.abs(states[2])):.3g} "
                        f"rad s, beyond integral_limit {integral_limit:.3g} (a trim moment "
                        f"counts in it): the anti-windup may have acted")
    out = AttitudeFit(axis=axis, gain_scale=gain, delay=delay, bandwidth=bandwidth,
                      damping=damping, initial_state=x0,
                      initial_state_std=np.sqrt(np.diag(cov)[2:]),
                      residual_rms=float(np.sqrt(np.mean(residual ** 2))), peak_moment=peak,
                      t=t, fitted=fitted, residual=residual, warnings=warnings)
    if delay_interval == "profile":
        out.delay_profile = _profile_delay(model, angle, s, tau, std_tau, sigma2, max_delay, axis)
    elif delay_interval != "wald":
        raise ValueError(f"delay_interval: expected 'wald' or 'profile', got {delay_interval!r}")
    return out


def _profile_delay(model, angle, s, tau, std_tau, sigma2, max_delay, name):
    """tau's profile-likelihood interval: the delays whose best fit over (s, initial
    state) raises the residual sum of squares by at most sigma^2 chi2_1(0.95)."""
    def rss(x):
        return float(np.sum(_fit_nuisance(model, angle, x[0], x[1])[0] ** 2))

    def profile(tt):
        r = minimize_scalar(lambda ss: rss((ss, tt)), bounds=(0.5 * s, 2.0 * s),
                            method="bounded", options={"xatol": 1e-7 * s})
        return r.fun

    best = rss((s, tau))
    limit = best + sigma2 * chi2.ppf(0.95, 1)

    def edge(sign):
        step = 3.0 * std_tau
        for _ in range(20):
            far = np.clip(tau + sign * step, 0.0, max_delay)
            if profile(far) > limit:
                return brentq(lambda tt: profile(tt) - limit, *sorted((tau, far)), xtol=1e-7)
            if far in (0.0, max_delay):
                return far
            step *= 2.0
        return tau + sign * np.inf

    return Estimate(f"{name}.delay_profile", tau, edge(-1), edge(+1), "s", std_tau)


def fit_link_delay(fits):
    """The link's delay (s) from several AttitudeFits of one drone, each on its own data
    (so independent): their inverse-variance mean, its interval widened by the excess
    scatter when they disagree beyond their noise (chi-square test at 1 %)."""
    d = np.array([f.delay.value for f in fits])
    w = 1.0 / np.array([f.delay.std for f in fits]) ** 2
    mean = float(np.sum(w * d) / np.sum(w))
    std = float(1.0 / np.sqrt(np.sum(w)))
    spread = float(np.sum(w * (d - mean) ** 2))
    if len(fits) > 1 and spread > chi2.ppf(0.99, len(fits) - 1):
        # The axes disagree beyond their noise: the model misses something (a different
        # delay per axis, saturation); widen by the excess scatter (Birge ratio).
        std *= np.sqrt(spread / (len(fits) - 1))
    return Estimate.normal("link_delay", mean, std, "s")
