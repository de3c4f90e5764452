"""From calibration flights' logs to the fits (``qpdrake identify``, docs/identification.md).

Each log is a flight.mcap of ``qpdrake calibrate`` (its scenario, attached, says which step
flew on which drone and when). From each it cuts the excitation's window, reads what the
fits need off the logged arrays, and runs them:

- ``attitude``: roll and pitch of the excited drone (the onboard loop's gain scale and the
  link's delay, fit_attitude_axis), and every drone's thrust scale with the payload's mass
  (fit_thrust_and_payload: the lean pushes sideways, across the cable);
- ``yaw``: the yaw loop (fit_attitude_axis on yaw);
- ``thrust`` and ``hover``: thrust scales and payload mass (fit_thrust_and_payload);
- every log: cable lengths (fit_cable_lengths) and the mocap's noise (fit_mocap_noise) on
  its hover before the excitation.

Estimates of one parameter from several flights are independent and are pooled by their
inverse variances.
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RollPitchYaw, RotationMatrix
from scipy.signal import savgol_filter
from scipy.spatial.transform import Rotation

from ..calibrate import SETTLE_S
from ..control.phases import FLIGHT
from ..model.state import StateLayout
from .attitude import fit_attitude_axis, fit_link_delay
from .estimate import Estimate, Identification
from .mocap import fit_cable_lengths, fit_mocap_noise
from .thrust import fit_thrust_and_payload

AXES = ("roll", "pitch", "yaw")


@dataclass
class Flight:
    """One calibration flight's log, cut to what the fits read."""

    path: str            # the log file
    step: str            # excitation step flown
    drone: int           # the excited drone
    t: np.ndarray        # row times, s (the log's)
    window: tuple        # (start, end) of the excitation, s, in t's clock
    quiet: tuple         # (start, end) of the hover before it, s
    x0: np.ndarray       # payload position, m, (k, 3)
    quat0: np.ndarray    # payload attitude [w, x, y, z], (k, 4)
    xq: np.ndarray       # measured quad positions, m, (k, n, 3)
    quat: np.ndarray     # quad attitudes [w, x, y, z], (k, n, 4)
    rpy: np.ndarray      # quad roll, pitch, yaw (unwrapped), rad, (k, n, 3)
    commands: np.ndarray  # commands as sent, (k, n, 4): roll, pitch, yaw (rad), thrust (N)
    taut: np.ndarray     # (k, n) bool, cables taut by the mocap


def _flight_start(logs):
    """Flight time the pilot clock starts at: PAC/CAC engaging (phase flight), else 0."""
    if "phase" not in logs:
        return 0.0
    t, phase = logs["phase"]
    at = np.flatnonzero(np.round(phase[:, 0]) == FLIGHT)
    return float(t[at[0]]) if len(at) else 0.0


def load_flight(log, scenario, params):
    """A Flight from ``log`` (sim.logs.FlightLog), flown as ``scenario`` (the log's own
    Scenario: its excitation) on the model ``params`` (SystemParams: attachment points and
    cable lengths to place the quads from the cables' measured stretch)."""
    ex = scenario.excitation
    logs = log.logs
    n = params.n
    layout = StateLayout(n, quad_attitudes=True)
    t, X = logs["measured_state"]
    sent = logs["commands_sent"] if "commands_sent" in logs else logs["commands"]
    if len(sent[0]) != len(t) or not np.array_equal(sent[0], t):
        raise ValueError(f"{log.path}: the commands and the measured state are not logged on "
                         "the same rows")
    S = layout.unpack_all(X)
    rho = np.asarray(params.payload.attachment_points, float)
    lengths = np.array([c.length for c in params.cables])
    attach = S.x0[:, None, :] + np.einsum("kab,nb->kna", S.R0, rho)
    if "cable_stretch" in logs:
        stretch = logs["cable_stretch"][1]
    else:
        stretch = np.ones((len(t), n))
    # The mocap's quad, where the estimate put it: along the cable, at the measured distance.
    xq = attach - (stretch * lengths)[:, :, None] * S.q
    quat0 = X[:, layout["quat0"]]
    quat = X[:, layout["quat"]].reshape(len(t), n, 4)
    rpy = np.array([[RollPitchYaw(RotationMatrix.ProjectToRotationMatrix(R)).vector()
                     for R in Rk] for Rk in S.R])
    rpy[:, :, 2] = np.unwrap(rpy[:, :, 2], axis=0)
    start = _flight_start(logs) + ex.start_s
    end = start + ex.duration_s() + SETTLE_S
    return Flight(path=log.path, step=ex.step, drone=ex.drone, t=t, window=(start, end),
                  quiet=(start - SETTLE_S + 0.5, start), x0=S.x0, quat0=quat0, xq=xq,
                  quat=quat, rpy=rpy, commands=sent[1].reshape(len(t), n, 4),
                  taut=stretch >= 0.99)


# Savitzky-Golay window the velocities for the drag are taken over, s (the thrust fit's).
_VELOCITY_WINDOW_S = 0.21


def drag_forces(t, positions, quats, drags):
    """The model's air drag on each body at its measured velocity, N, world, (N, B, 3):
    positions (N, B, 3) m and quats (N, B, 4) [w, x, y, z] of B bodies, drags their
    AirDrag (params.py: per body axis, -(linear v + quadratic |v| v), still air)."""
    h = float(np.median(np.diff(t)))
    w = 2 * int(round(_VELOCITY_WINDOW_S / h / 2)) + 1
    v = savgol_filter(positions, w, 3, deriv=1, delta=h, axis=0, mode="interp")
    out = np.zeros_like(v)
    for b, drag in enumerate(drags):
        R = Rotation.from_quat(np.roll(quats[:, b], -1, axis=1))     # scipy: x, y, z, w
        vb = R.inv().apply(v[:, b])
        fb = -(np.asarray(drag.linear) * vb + np.asarray(drag.quadratic) * np.abs(vb) * vb)
        out[:, b] = R.apply(fb)
    return out


def _rows(f, span):
    return (f.t >= span[0]) & (f.t < span[1])


# What the fits' own intervals (noise only) leave out: the mean bias of each pooled
# estimate over 20 seeds of simulated calibration flights against their known truth
# (docs/identification.md): thrust scales 0.1 %, the payload's mass 0.3 %, gain scales
# 0.2 %, cable lengths 4 um, the delay 36 us. Relative floors (a share of the value) or
# absolute ones (in the estimate's unit), added in quadrature to the pooled standard error.
FLOORS = {"thrust_scale": ("relative", 0.001), "payload.mass": ("relative", 0.003),
          "gain_scale": ("relative", 0.002), "length": ("absolute", 1e-5),
          "link_delay": ("absolute", 5e-5)}


def _floor(name, value):
    for key, (kind, size) in FLOORS.items():
        if name.endswith(key):
            return size * abs(value) if kind == "relative" else size
    return 0.0


def _pool(name, estimates, unit):
    """Inverse-variance pooling of independent estimates of one parameter, its interval
    widened by the parameter's floor (FLOORS); None when no estimate is bounded."""
    est = [e for e in estimates if e.bounded and e.std > 0]
    if not est:
        return None
    w = np.array([1.0 / e.std ** 2 for e in est])
    value = float(np.sum(w * [e.value for e in est]) / w.sum())
    std = 1.0 / np.sqrt(w.sum())
    floor = _floor(name, value)
    if len(est) == 1 and not floor:
        e = est[0]                  # its own interval (it need not be symmetric)
        return Estimate(name, e.value, e.low, e.high, unit, e.std)
    out = Estimate.normal(name, value, float(np.hypot(std, floor)), unit)
    if name == "link_delay" or name.endswith(".delay"):
        out = Estimate(name, out.value, max(out.low, 0.0), out.high, unit, out.std)
    return out


@dataclass
class Result:
    """What identification found: pooled estimates, every fit, and what to warn about."""

    pooled: dict                      # parameter name -> Estimate (the patch's numbers)
    identification: Identification    # every fit's estimates and residuals
    warnings: list = field(default_factory=list)


def identify_flights(flights, params):
    """Fit every Flight in ``flights`` on the model ``params`` (SystemParams: nominal gains,
    inertias, masses); a Result with each parameter pooled over the flights."""
    ident = Identification()
    warnings = []
    per = {}                  # parameter -> [Estimate from each flight]

    def keep(name, estimate, tag):
        renamed = Estimate(f"{tag}:{estimate.name}", estimate.value, estimate.low,
                           estimate.high, estimate.unit, estimate.std)
        per.setdefault(name, []).append(estimate)
        return renamed

    delays = []
    for k, f in enumerate(flights):
        tag = f"flight {k} ({f.step}, drone {f.drone})"
        i = f.drone
        if len(f.t) == 0 or f.t[-1] < f.window[1]:
            # A flight that ended early (a crash, a person's stop) is not the excitation.
            warnings.append(f"{tag}: {f.path} ends at {f.t[-1] if len(f.t) else 0:.2f} s, "
                            f"before its excitation's end at {f.window[1]:.2f} s: not used")
            continue
        q = params.quads[i]
        win = _rows(f, f.window)
        fits = []
        axes = {"attitude": (0, 1), "yaw": (2,)}.get(f.step, ())
        for a in axes:
            if f.step == "attitude":
                # Roll's doublets fill the first half of the window, pitch's the second.
                half = 0.5 * (f.window[0] + f.window[1] - SETTLE_S)
                span = (f.window[0] - 0.5, half + 0.5) if a == 0 else (half - 0.5, f.window[1])
                rows = _rows(f, span)
            else:
                rows = win
            pid = q.attitude_pid
            fit = fit_attitude_axis(f.t[rows], f.commands[rows, i, a], f.rpy[rows, i, a],
                                    float(np.asarray(q.inertia)[a][a]), pid.kp[a], pid.ki[a],
                                    pid.kd[a], pid.integral_limit[a], q.max_moment[a],
                                    axis=AXES[a])
            fits.append(fit)
            warnings += [f"{tag}, {AXES[a]}: {w}" for w in fit.warnings]
            ident.estimates.append(keep(f"quad[{i}].{AXES[a]}.gain_scale", fit.gain_scale, tag))
            for e in (fit.bandwidth, fit.damping):
                ident.estimates.append(keep(f"quad[{i}].{e.name}", e, tag))
            ident.residuals.extend(fit.residuals)
        if fits:
            delay = fit_link_delay(fits)
            delays.append(delay)
            ident.estimates.append(keep("link_delay", delay, tag))
        if f.step in ("attitude", "thrust", "hover"):
            delay = delays[-1].value if delays else 0.0
            rows = win if f.step != "hover" else _rows(f, (f.quiet[0], f.t[-1])) & \
                f.taut.all(axis=1)
            # The model's drag at the measured velocities: sideways motion in the doublets
            # would otherwise read as thrust.
            drag = drag_forces(f.t, np.concatenate([f.x0[:, None], f.xq], axis=1),
                               np.concatenate([f.quat0[:, None], f.quat], axis=1),
                               [params.payload.drag] + [qq.drag for qq in params.quads])
            fit = fit_thrust_and_payload(
                f.t, f.commands[:, :, 3], f.xq, f.quat, f.x0, f.quat0,
                params.payload.attachment_points, [qq.mass for qq in params.quads],
                max_thrust=[qq.max_thrust * qq.thrust_scale for qq in params.quads],
                delay=delay, mask=rows & f.taut.all(axis=1), gravity=params.gravity, block=1.0,
                known_quad_force=drag[:, 1:], known_payload_force=drag[:, 0])
            warnings += [f"{tag}, thrust: {w}" for w in fit.warnings]
            for e in fit.thrust_scale:
                ident.estimates.append(keep(e.name, e, tag))
            ident.estimates.append(keep("payload.mass", fit.payload_mass, tag))
            ident.residuals.extend(fit.residuals)
        # The geometry is the same whatever the motion: every taut row of the flight.
        quiet = _rows(f, (f.quiet[0], f.window[1])) & f.taut.all(axis=1)
        if quiet.sum() > 500:
            cables = fit_cable_lengths(f.x0[quiet], f.quat0[quiet], f.xq[quiet],
                                       params.payload.attachment_points, t=f.t[quiet])
            for e in cables.estimates:
                ident.estimates.append(keep(e.name, e, tag))
            # The noise on the hover before the excitation only: the doublets' jerks and
            # the held heights' moves would leak into the differences.
            still = _rows(f, f.quiet)
            noise = fit_mocap_noise(f.t[still], f.x0[still])
            for e in noise.estimates:
                ident.estimates.append(keep(f"mocap.{e.name}", e, tag))
    pooled = {}
    for name, estimates in per.items():
        p = _pool(name, estimates, estimates[0].unit)
        if p is not None:
            pooled[name] = p
    return Result(pooled=pooled, identification=ident, warnings=warnings)


def identify_logs(paths, scenario):
    """Read and fit the calibration logs ``paths`` (flight.mcap files) against
    ``scenario`` (the Scenario to patch: its model's nominal numbers); returns (Result, the
    model's SystemParams). Raises ValueError naming the file for a log that cannot be read
    or was not a calibration flight, or one of another mechanism."""
    from ..sim.logs import read_flight_log
    from ..scenario import ScenarioError, scenario_from_log_text
    params = scenario.system.build()
    flights = []
    for path in paths:
        log = read_flight_log(path)
        if log.scenario_text is None:
            raise ValueError(f"{path}: the log carries no scenario (it says which step flew)")
        try:
            flown = scenario_from_log_text(log.scenario_text)
        except ScenarioError as e:
            raise ValueError(f"{path}: its scenario: {e}") from None
        if flown.excitation.step == "none":
            raise ValueError(f"{path}: not a calibration flight (its scenario's excitation.step "
                             "is none; fly one with qpdrake calibrate)")
        if log.n != params.n:
            raise ValueError(f"{path}: a flight of {log.n} quads; the scenario has {params.n}")
        flights.append(load_flight(log, flown, params))
    return identify_flights(flights, params), params
