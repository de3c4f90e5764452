"""How closely a flight flew the flight its design promised: the numbers a redesign is
judged by.

A pilot-model flight (the paper's square) is measured against a reference flight of the
same pilot: the scenario flown on the model's own world, the flight the design promises.
The pilot's lag behind its target is in both and cancels; what is left is what the world's
difference from the model does. Two designs flown on the same true world compare by it.
"""

import numpy as np

from ..control.phases import FLIGHT

# The payload has settled once it stays this close to its last target, m.
SETTLED_M = 0.02


def _pilot_start(logs):
    """Flight time the pilot's clock starts at (PAC/CAC engaging; 0 with no phases), s."""
    if "phase" not in logs:
        return 0.0
    tp, phase = logs["phase"]
    flying = np.flatnonzero(np.round(phase[:, 0]) == FLIGHT)
    return float(tp[flying[0]]) if len(flying) else np.inf


def tracking(scenario, logs, reference_logs, layout):
    """{rms_m, max_m, final_m, settling_s, hover_cable_deg} of a flight (``logs``, {name: (t, X)}) of
    ``scenario`` (Scenario: its pilot's waypoints) against ``reference_logs`` (the same
    pilot on the model's world): the payload's distance from the reference's over the
    waypoints (RMS and largest, m), from the last waypoint at the end (m), and the time
    after the last waypoint until the payload stays within SETTLED_M of it (s; inf if it
    never does), and the cables' largest angle from vertical in the hover after the last
    waypoint's settling (deg: what the mocap's noise costs). ``layout``: StateLayout of both."""
    waypoints = scenario.pilot.waypoints
    last_t = waypoints[-1].time if waypoints else 0.0
    last_p = np.asarray(waypoints[-1].position if waypoints else scenario.target, float)
    t, X = logs["true_state"]
    tr, Xr = reference_logs["true_state"]
    S, R = layout.unpack_all(X), layout.unpack_all(Xr)
    clock = t - _pilot_start(logs)
    ref_clock = tr - _pilot_start(reference_logs)
    ref = np.column_stack([np.interp(clock, ref_clock, R.x0[:, a]) for a in range(3)])
    err = np.linalg.norm(S.x0 - ref, axis=1)
    during = (clock >= 0) & (clock <= last_t)
    to_last = np.linalg.norm(S.x0 - last_p, axis=1)
    angle = np.degrees(np.arccos(np.clip(-S.q[:, :, 2], -1.0, 1.0))).max(axis=1)
    after = np.flatnonzero(clock > last_t)
    ok = to_last < SETTLED_M
    settling = np.inf
    if len(after):
        bad = after[~ok[after]]
        if len(bad) == 0:
            settling = 0.0
        elif bad[-1] < after[-1]:
            settling = float(clock[bad[-1] + 1] - last_t)
    return dict(rms_m=float(np.sqrt(np.mean(err[during] ** 2))),
                max_m=float(err[during].max()), final_m=float(to_last[-1]),
                settling_s=settling,
                hover_cable_deg=float(angle[after[clock[after] > last_t + settling]].max())
                if np.isfinite(settling) and len(after) else np.nan)
