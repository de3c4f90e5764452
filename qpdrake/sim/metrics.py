"""What a flight is judged on (the performance functions of docs/outputs.md), from the logs.

Psi_q_i = 1 - q_di . q_i (q_di = -e3) and Psi_R0 = 1/2 tr(I - R0d^T R0) (R0d = I):
zero when cable i hangs straight and the payload is level, 2 and 2 at worst.
"""

import numpy as np

from ..control.envelope import LIMITS
from ..control.phases import FLIGHT, PHASE_NAMES
from ..model import crash, dynamics
from ..model.switches import JERK_FIELDS
from ..design.controllability import collinear_spin_axis

# A body this close above the floor (m) is on it; one higher than CLEAR_M has left it.
CONTACT_M = 0.002
CLEAR_M = 0.02


def performance(layout, params, states, modes=None):
    """Psi_q (k, n), Psi_R0 (k,), quad positions (k, n, 3), tilt (k, n) in deg from true states.

    modes (k, n; 1 taut, 0 slack) read slack cables' slots as r_i (their quads' positions
    are then right; their Psi_q is that of the direction to the quad, 1 - |r_i| short).

    For a payload with an uncontrollable spin (a rod), Psi_R0 measures only the
    attitude the cables can correct: with a the rod's axis, Psi_R0 = 1 - a . R0 a
    (the spin about a is named and excluded, never hidden: metrics say so).
    """
    p = params.arrays()
    axis = collinear_spin_axis(params.arrays()["rho"])
    st = layout.unpack_all(states, modes)
    psi_q = 1.0 + st.q[..., 2]
    if axis is None:
        psi_R = 0.5 * (3.0 - np.trace(st.R0, axis1=-2, axis2=-1))
    else:
        psi_R = 1.0 - (axis @ st.R0) @ axis
    tilt = np.degrees(np.arccos(np.clip(st.R[..., 2, 2], -1, 1)))
    return psi_q, psi_R, dynamics.quad_positions(p, st), tilt


def flight_metrics(layout, params, logs, info, floor_z=0.0, envelope=None):
    """metrics.json's content (names and units in docs/outputs.md); floor_z (m) for the
    touchdowns of a flight with take-off and landing; envelope (EnvelopeSettings, or None)
    for how near the flight came to its floor clearance and geofence."""
    t, X = logs["true_state"]
    modes = logs["cable_taut"][1] if "cable_taut" in logs else None
    psi_q, psi_R, xq, tilt = performance(layout, params, X, modes)
    t_tension, tension = logs["tension"]
    last = t >= (t[-1] - 1.0)
    ground = {}
    if "phase" in logs:
        # PAC/CAC are judged where they fly the payload (phase flight); on the floor the
        # cables are slack by design and the errors mean nothing.
        ground = ground_metrics(layout, params, logs, floor_z)
        flying = logs["phase"][1][:, 0].round() == FLIGHT
        if flying.any():
            psi_q, psi_R, tilt, tension, xq = psi_q[flying], psi_R[flying], tilt[flying], \
                tension[flying], xq[flying]
            last = t[flying] >= t[flying][-1] - 1.0
    offsets = [(xq[:, i] - xq[:, 0]).mean(axis=0).tolist() for i in range(1, params.n)]
    flying = logs["phase"][1][:, 0].round() == FLIGHT if "phase" in logs else \
        np.ones(len(t), bool)
    axis = collinear_spin_axis(params.arrays()["rho"])
    return dict(
        duration_s=info["duration_s"],
        wall_s=info["wall_s"],
        realtime_factor=info["duration_s"] / info["wall_s"] if info["wall_s"] > 0 else None,
        max_cable_error=float(psi_q.max()),
        max_payload_error=float(psi_R.max()),
        final_cable_error=float(psi_q[last].max()),
        final_payload_error=float(psi_R[last].max()),
        min_tension_N=float(tension.min()),
        max_tilt_deg=float(tilt.max()),
        leader_follower_offset_m=offsets,
        crashed=bool(info["crashed"]),
        crash_reason=info["crash_reason"],
        crash_time_s=info["crash_time_s"],
        payload_error_note=None if axis is None else (
            f"the payload's spin about its axis {np.round(axis, 6).tolist()} is "
            "uncontrollable (collinear attachment points) and excluded: Psi_R0 = 1 - a . R0 a"),
        **approach_metrics(params, X, floor_z),
        **envelope_reach(layout, params, t, X, logs.get("commands"), flying, floor_z,
                         envelope),
        **cable_metrics(t, modes, logs.get("cable_jerks")),
        **envelope_metrics(logs.get("envelope")),
        **ground,
    )


def approach_metrics(params, X, floor_z=None):
    """closest_approach_m: {rule: the closest the flight came to it, m} over the states X,
    for each rule of the mechanism running into itself (model.crash.APPROACHES: rotor discs
    apart, rotors from the payload, rotors from another drone's taut cable, taut cables
    apart, a drone's height above its own taut cable's attachment); None where the flight
    never had such a pair. floor_z (m, world z; None: no floor): drones resting on it are
    not judged against the payload (model.crash.REST_M)."""
    geometry = crash.compiled_geometry()
    p = params.arrays()
    args = (np.ascontiguousarray(p["rho"], float).ravel(), np.ascontiguousarray(p["l"], float),
            np.ascontiguousarray([q.rotor_radius for q in params.quads], float),
            np.ascontiguousarray(params.payload.half_extents, float), params.n,
            crash.rest_height(floor_z))
    out = np.empty(crash.GEOMETRY_SIZE)
    near = np.full(len(crash.APPROACHES), np.inf)
    for x in X:
        geometry(np.ascontiguousarray(x, float), *args, out)
        np.minimum(near, out[:len(near)], out=near)
    return dict(closest_approach_m={name: float(v) if np.isfinite(v) else None
                                    for name, v in zip(crash.APPROACHES, near)})


def envelope_reach(layout, params, t, X, commands, flying, floor_z, envelope):
    """How near the flight came to the envelope's limits, over phase flight when there are
    phases (docs/outputs.md): the centre of mass's largest horizontal speed, climb and sink
    (m/s), the largest lean asked of the leader (its command, deg) and the largest it flew
    (deg), the payload's fastest turn about any of its own axes (deg/s); with ``envelope``
    also how far the payload (its centre and attachment points) went below the floor
    clearance once it had reached it (m; negative: the margin kept; None if it never
    reached it) and how far any body went outside the geofence (m; negative: the margin
    kept)."""
    p = params.arrays()
    X = X[flying] if flying.any() else X[:0]
    st = layout.unpack_all(X)
    v = dynamics.com_velocity(p, st)
    heights = np.minimum(st.x0[:, 2],
                         dynamics.attachment_points(p, st)[..., 2].min(axis=-1)) - floor_z
    bodies = np.concatenate([st.x0[:, None, :], dynamics.quad_positions(p, st)], axis=1)
    tilt = np.degrees(np.arccos(np.clip(st.R[:, 0, 2, 2], -1.0, 1.0)))
    rate = np.degrees(np.abs(st.Omega0).max(axis=-1))
    out = dict(max_com_speed_mps=None, max_climb_mps=None, max_sink_mps=None,
               max_lean_asked_deg=None, max_leader_tilt_deg=None, max_payload_rate_deg_s=None,
               floor_clearance_lost_m=None, geofence_excess_m=None)
    if not len(X):
        return out
    out.update(max_com_speed_mps=float(np.hypot(v[:, 0], v[:, 1]).max()),
               max_climb_mps=float(max(v[:, 2].max(), 0.0)),
               max_sink_mps=float(max(-v[:, 2].min(), 0.0)),
               max_leader_tilt_deg=float(tilt.max()), max_payload_rate_deg_s=float(rate.max()))
    if commands is not None:
        # The leader's command (the log's first four entries) where the flight was flying.
        tc, c = commands
        at = np.clip(np.searchsorted(t, tc, side="right") - 1, 0, len(t) - 1)
        c = c[flying[at]]
        if len(c):
            out["max_lean_asked_deg"] = float(np.degrees(np.hypot(c[:, 0], c[:, 1]).max()))
    if envelope is not None:
        # A clearance is lost only once it was had: a payload climbing from the floor is
        # below it by design (the envelope then holds it to the highest it has been).
        had = np.maximum.accumulate(heights) >= envelope.floor_clearance_m
        if had.any():
            out["floor_clearance_lost_m"] = float(envelope.floor_clearance_m
                                                  - heights[had].min())
        b = bodies
        (x0, x1), (y0, y1) = envelope.geofence_x_m, envelope.geofence_y_m
        excess = np.stack([x0 - b[..., 0], b[..., 0] - x1, y0 - b[..., 1], b[..., 1] - y1,
                           b[..., 2] - envelope.ceiling_m])
        out["geofence_excess_m"] = float(excess.max())
    return out


def envelope_metrics(log):
    """envelope_active_s: {limit: seconds the envelope limited the leader's command by it}
    (control/envelope.py), from its ``active`` log; None without an envelope."""
    if log is None:
        return dict(envelope_active_s=None)
    t, flags = log
    dt = np.diff(t, append=t[-1]) if len(t) else np.zeros(0)
    return dict(envelope_active_s={name: float(np.sum(dt[flags[:, k] > 0.5]))
                                   for k, name in enumerate(LIMITS)})


def cable_metrics(t, modes, jerks):
    """Slack time and jerks per cable (hybrid cables; empty otherwise): slack_time_s (s,
    sampled at the log rate), jerks (count), largest jerk impulse (N s), last jerk time (s)."""
    if modes is None:
        return {}
    dt = np.diff(t, prepend=t[0])
    out = dict(slack_time_s=[float(v) for v in ((modes < 0.5) * dt[:, None]).sum(axis=0)])
    if jerks is not None:
        t_j, rec = jerks[0], jerks[1].reshape(len(jerks[1]), -1, JERK_FIELDS)
        last = rec[-1]
        out.update(jerks=[int(c) for c in last[:, 0]],
                   max_jerk_impulse_Ns=[float(v) for v in last[:, 1]],
                   last_jerk_time_s=[float(v) if c > 0 else None for c, v in last[:, [0, 2]]],
                   jerk_events=jerk_events(rec))
    return out


def jerk_events(rec):
    """Every jerk taut from a logged jerk record (k, n, JERK_FIELDS): cable, time (s) and
    impulse (N s; a jerk's peak tension is an impulse in the rigid-cable model), in time
    order. Jerks of one cable within one log period (a rattle) are one entry: the last of
    them, with ``count`` how many (the largest of all is max_jerk_impulse_Ns)."""
    events = []
    prev = np.zeros(rec.shape[1:])
    for row in rec:
        for i in np.flatnonzero(row[:, 0] > prev[:, 0]):
            count = int(row[i, 0] - prev[i, 0])
            events.append(dict(cable=int(i), time_s=float(row[i, 2]),
                               impulse_Ns=float(row[i, 3]), count=count))
        prev = row
    return sorted(events, key=lambda e: e["time_s"])


def ground_metrics(layout, params, logs, floor_z):
    """Take-off and landing (control.phases): when each phase began (phase_times_s), when
    the payload left the floor (liftoff_time_s), and every touchdown of the payload or a
    quad onto the floor: body, time (s) and sink speed (m/s) just before it, sampled at
    the log rate (touchdowns, max_touchdown_speed_mps)."""
    t, X = logs["true_state"]
    modes = logs["cable_taut"][1] if "cable_taut" in logs else None
    phase = logs["phase"][1][:, 0].round().astype(int)
    times = {}
    for k in np.flatnonzero(np.diff(phase, prepend=-1)):
        times.setdefault(PHASE_NAMES[phase[k]], float(t[k]))
    p = params.arrays()
    st = layout.unpack_all(X, modes)
    heights = np.concatenate([dynamics.attachment_points(p, st)[..., 2].min(axis=-1)[:, None],
                              dynamics.quad_positions(p, st)[..., 2]], axis=1) - floor_z
    sinks = -np.concatenate([st.v0[:, 2:3], dynamics.quad_velocities(p, st)[..., 2]], axis=1)
    bodies = ["payload"] + [f"quad {i}" for i in range(params.n)]
    touchdowns = []
    for b, name in enumerate(bodies):
        airborne = False
        for k in range(len(t)):
            if heights[k, b] > CLEAR_M:
                airborne = True
            elif airborne and heights[k, b] <= CONTACT_M:
                # the speed it came down at: the sample before contact stopped it
                touchdowns.append(dict(body=name, time_s=float(t[k]),
                                       speed_mps=float(max(sinks[max(k - 1, 0), b], 0.0))))
                airborne = False
    lifted = np.flatnonzero(heights[:, 0] > CLEAR_M)
    return dict(phase_times_s=times,
                liftoff_time_s=float(t[lifted[0]]) if len(lifted) else None,
                touchdowns=touchdowns,
                max_touchdown_speed_mps=max((d["speed_mps"] for d in touchdowns), default=None))
