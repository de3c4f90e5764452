"""The envelope's filter, compiled: one frame's command limited on the closed loop's linear
model (control/envelope.py says what it limits and why; docs/envelope.md how).

protect_kernel is a scalar loop numba compiles for one signature (common/jit.py): the
Envelope calls it every frame, ``protect`` is the same from Python for tests and tools.
"""

import functools
import math

import numpy as np

from ..common import jit

# Which limit acted on a command (the ``active`` output's entries).
LIMITS = ("lean", "lean_rate", "speed", "climb", "floor", "geofence", "spacing",
          "payload_rate", "yaw_rate")
_N_LIMITS = len(LIMITS)
# Each limit's flag in protect_kernel's out (after the command's 4), LIMITS order.
(_LEAN_FLAG, _LEAN_RATE_FLAG, _SPEED_FLAG, _CLIMB_FLAG, _FLOOR_FLAG, _FENCE_FLAG,
 _SPACING_FLAG, _RATE_FLAG, _YAW_RATE_FLAG) = range(_N_LIMITS)
# The gravity the limits are stated in (a lean of atan(a / G) gives an acceleration a), m/s^2.
G = 9.81
# The speed limit's 16-gon, inside the circle: its sides' normals and their distance.
_SPEED_SIDES = 16
_DIRECTIONS_C = np.cos(2 * math.pi * np.arange(_SPEED_SIDES) / _SPEED_SIDES)
_DIRECTIONS_S = np.sin(2 * math.pi * np.arange(_SPEED_SIDES) / _SPEED_SIDES)
_INSIDE = math.cos(math.pi / _SPEED_SIDES)


# protect's lim vector (pack_limits packs it).
(_LEAN, _LEAN_STEP, _SPEED, _CLIMB, _SINK, _FLOOR, _X_LO, _X_HI, _Y_LO, _Y_HI, _CEILING,
 _SPACING, _HOVER, _RATE, _YAW_STEP, _RATE_FRAMES) = range(16)
_LIM_SIZE = 16
# How far ahead the payload's rates are checked, s.
RATE_HORIZON_S = 0.2
# A body's floor reference before the flight phase (none yet), m.
NO_FLOOR = -1e9
# How far below the highest it has reached (up to the clearance) a body may go on the way, m.
FLOOR_ALLOWANCE_M = 0.005


def out_size(n):
    """protect_kernel's out size for n quads: command (4), LIMITS flags, floor references
    (n + 1)."""
    return 4 + len(LIMITS) + n + 1


def pack_limits(settings, model, floor_z, dt, g=G):
    """protect_kernel's limits vector: the lean (rad), lean and yaw steps per command (rad),
    the planned speed, climb and sink (m/s), the floor's clearance height (m), the geofence
    x and y ranges and ceiling (m, each model_margin_m inside the settings'), the spacing
    margin (m), the leader's hover thrust (N) and the payload's planned angular rate
    (rad/s); dt (s) the command period."""
    plan = 1.0 - settings.model_margin
    lim = np.empty(_LIM_SIZE)
    lim[_LEAN] = settings.lean_limit(g)
    lim[_LEAN_STEP] = math.radians(settings.max_lean_rate_deg_s) * dt
    lim[_YAW_STEP] = math.radians(settings.max_yaw_rate_deg_s) * dt
    lim[_SPEED] = plan * settings.max_speed_mps * _INSIDE
    lim[_CLIMB], lim[_SINK] = plan * settings.max_climb_mps, plan * settings.max_sink_mps
    inside = settings.model_margin_m
    lim[_FLOOR] = floor_z + settings.floor_clearance_m + inside
    lim[_X_LO], lim[_X_HI] = settings.geofence_x_m[0] + inside, settings.geofence_x_m[1] - inside
    lim[_Y_LO], lim[_Y_HI] = settings.geofence_y_m[0] + inside, settings.geofence_y_m[1] - inside
    lim[_CEILING] = settings.ceiling_m - inside
    lim[_SPACING] = settings.spacing_margin_m
    lim[_HOVER] = model.hover_thrust
    lim[_RATE] = plan * math.radians(settings.max_payload_rate_deg_s)
    # The payload's rates are checked over the first RATE_HORIZON_S only: what the command
    # itself spins up, where the linear model holds (over the whole horizon it predicted
    # 54 deg/s for a gentle square's corner that turned at 34).
    lim[_RATE_FRAMES] = int(np.searchsorted(model.frames, RATE_HORIZON_S / dt + 1e-9,
                                            side="right"))
    return lim


def _third_column(w, a, b, c):
    """The rotation's third column (the thrust axis) of the unit quaternion [w, a, b, c]."""
    return 2 * (a * c + b * w), 2 * (b * c - a * w), 1 - 2 * (a * a + b * b)


def as_modelled(x, n, out):
    """out = x as the model sees it: every quad's attitude the one with the same thrust
    axis and no heading of its own (the shortest turn from level), its body rates turned
    alike (where a quad's nose points changes nothing the model sees). The payload keeps
    its heading: PAC holds the payload's attitude to a world-fixed one, yaw included, so
    the mechanism turned about the vertical is not the same loop (turned back into the
    model's heading, a triangle dragged round by the pilot was predicted to spin up to 26
    deg/s and PAC spun it to 48)."""
    for k in range(x.shape[0]):
        out[k] = x[k]
    iq0, iv0 = 3 + 3 * n, 7 + 7 * n
    for i in range(n):
        k = iq0 + 4 + 4 * i
        w, a, b, c = out[k], out[k + 1], out[k + 2], out[k + 3]
        norm = math.sqrt(w * w + a * a + b * b + c * c)
        w, a, b, c = w / norm, a / norm, b / norm, c / norm
        bx, by, bz = _third_column(w, a, b, c)
        # Shortest turn from e3 to the thrust axis: [1 + bz, -by, bx, 0], normalised.
        fw, fx, fy = 1.0 + bz, -by, bx
        fn = math.sqrt(fw * fw + fx * fx + fy * fy)
        fw, fx, fy = fw / fn, fx / fn, fy / fn
        out[k], out[k + 1], out[k + 2], out[k + 3] = fw, fx, fy, 0.0
        # Body rates: to the world with R, back with the heading-free F: F^T R Omega.
        r = iv0 + 6 + 3 * n + 3 * i
        ox, oy, oz = x[r], x[r + 1], x[r + 2]
        R = np.empty(9)
        R[0], R[1], R[2] = 1 - 2 * (b * b + c * c), 2 * (a * b - c * w), 2 * (a * c + b * w)
        R[3], R[4], R[5] = 2 * (a * b + c * w), 1 - 2 * (a * a + c * c), 2 * (b * c - a * w)
        R[6], R[7], R[8] = 2 * (a * c - b * w), 2 * (b * c + a * w), 1 - 2 * (a * a + b * b)
        gx = R[0] * ox + R[1] * oy + R[2] * oz
        gy = R[3] * ox + R[4] * oy + R[5] * oz
        gz = R[6] * ox + R[7] * oy + R[8] * oz
        F = np.empty(9)
        F[0], F[1], F[2] = 1 - 2 * fy * fy, 2 * fx * fy, 2 * fy * fw
        F[3], F[4], F[5] = 2 * fx * fy, 1 - 2 * fx * fx, -2 * fx * fw
        F[6], F[7], F[8] = -2 * fy * fw, 2 * fx * fw, 1 - 2 * (fx * fx + fy * fy)
        out[r] = F[0] * gx + F[3] * gy + F[6] * gz
        out[r + 1] = F[1] * gx + F[4] * gy + F[7] * gz
        out[r + 2] = F[2] * gx + F[5] * gy + F[8] * gz


def _check(slack, grow, kind, state):
    """One constraint row: ``slack`` the room left braking from now, ``grow`` how fast
    sending the pilot's command eats it (per unit kappa); state = [kappa, worst, binding]."""
    if slack < -state[1]:                  # braking itself breaks it: the model is off here
        state[1], state[2], state[0] = -slack, kind, 0.0
    if state[0] > 0.0 and grow > 1e-12:
        room = slack / grow
        if room < state[0]:
            state[0], state[2] = max(room, 0.0), kind


def protect_kernel(cmd, x, prev, has_prev, floor_ref, n, S, x_hover, C, P, Q, y_hover, brake,
                   apart, reach, pairs, rate_axes, lim, seen, out):
    """out[0:4] = the command to send for the pilot's ``cmd`` at the measured state x
    (plant layout, quad attitudes) after ``prev`` (the last one sent, if has_prev),
    out[4:4 + len(LIMITS)] = which LIMITS acted (control/envelope.py), the rest the payload's
    and each attachment point's floor reference after this frame (m: the highest each has
    been in the flight phase, at most the clearance; floor_ref the one before, NO_FLOOR
    at the phase's start); the model's arrays as EnvelopeModel's (P and Q flattened to
    (K m, nz) and (K m, 3)), lim from pack_limits, seen scratch (x's size). A scalar
    loop, compiled: it runs every frame."""
    roll, pitch, yaw, thrust = cmd[0], cmd[1], cmd[2], cmd[3]
    flags = 4 + _N_LIMITS
    for k in range(4, flags):
        out[k] = 0.0
    as_modelled(x, n, seen)
    if has_prev:                          # the heading asked, at most a yaw step from the last
        turn = yaw - prev[2]
        turn = math.atan2(math.sin(turn), math.cos(turn))
        if abs(turn) > lim[_YAW_STEP]:
            yaw = prev[2] + math.copysign(lim[_YAW_STEP], turn)
            out[4 + _YAW_RATE_FLAG] = 1.0
    c, s = math.cos(yaw), math.sin(yaw)
    # The pilot's tilt about the world's axes (the acceleration asked, g (pitch, -roll) in
    # the command's yaw frame, turned into the world's).
    ax, ay = c * pitch + s * roll, s * pitch - c * roll
    rw, pw = -ay, ax
    lean = math.sqrt(rw * rw + pw * pw)
    clamped = lean > lim[_LEAN]
    if clamped:
        rw, pw = rw * lim[_LEAN] / lean, pw * lim[_LEAN] / lean
        out[4 + _LEAN_FLAG] = 1.0
    for k in range(seen.shape[0]):
        seen[k] = seen[k] - x_hover[k]
    z = np.dot(S, seen)
    bk = np.dot(brake, z)
    d0, d1, d2 = rw - bk[0], pw - bk[1], thrust - lim[_HOVER] - bk[2]
    Y = np.dot(P, z)
    D = Q[:, 0] * d0 + Q[:, 1] * d1 + Q[:, 2] * d2
    now = np.dot(C, z)
    m = y_hover.shape[0]
    for j in range(m):
        now[j] += y_hover[j]
    frames = Y.shape[0] // m
    for b_ in range(n + 1):               # the floor references, up to the clearance
        k = 5 if b_ == 0 else 5 + b_
        out[flags + b_] = min(lim[_FLOOR], max(floor_ref[b_], now[k]))
    state = np.array([1.0, 1e-9, -1.0])
    rate_frames = int(lim[_RATE_FRAMES])
    quads0 = 6 + n
    for f in range(frames):
        base = f * m
        vx, vy, vz = Y[base] + y_hover[0], Y[base + 1] + y_hover[1], Y[base + 2] + y_hover[2]
        dvx, dvy, dvz = D[base], D[base + 1], D[base + 2]
        for j in range(_SPEED_SIDES):
            cj, sj = _DIRECTIONS_C[j], _DIRECTIONS_S[j]
            _check(lim[_SPEED] - (cj * vx + sj * vy), cj * dvx + sj * dvy, _SPEED_FLAG,
                   state)
        _check(lim[_CLIMB] - vz, dvz, _CLIMB_FLAG, state)
        _check(lim[_SINK] + vz, -dvz, _CLIMB_FLAG, state)
        # Below the clearance a body is held near the highest it has been, which never
        # goes down: a bound that follows the body ("never lower than now, less a slack")
        # lets it creep by the slack every frame (5 mm a frame lost 12 cm of clearance to a
        # full-stick pilot), and one with no slack at all locks the pilot out on the way up.
        for b_ in range(n + 1):           # the payload's centre, then its attachments
            k = 5 if b_ == 0 else 5 + b_
            floor = out[flags + b_] - FLOOR_ALLOWANCE_M
            _check((Y[base + k] + y_hover[k]) - floor, -D[base + k], _FLOOR_FLAG, state)
        for b_ in range(n + 1):           # the payload, then each quad
            k = 3 if b_ == 0 else quads0 + 3 * (b_ - 1)
            ux, uy, uz = Y[base + k] + y_hover[k], Y[base + k + 1] + y_hover[k + 1], \
                Y[base + k + 2] + y_hover[k + 2]
            dux, duy, duz = D[base + k], D[base + k + 1], D[base + k + 2]
            nx, ny, hz = now[k], now[k + 1], now[k + 2]
            _check(max(lim[_X_HI], nx) - ux, dux, _FENCE_FLAG, state)
            _check(ux - min(lim[_X_LO], nx), -dux, _FENCE_FLAG, state)
            _check(max(lim[_Y_HI], ny) - uy, duy, _FENCE_FLAG, state)
            _check(uy - min(lim[_Y_LO], ny), -duy, _FENCE_FLAG, state)
            _check(max(lim[_CEILING], hz) - uz, duz, _FENCE_FLAG, state)
        for p_ in range(pairs.shape[0]):
            i, j = int(pairs[p_, 0]), int(pairs[p_, 1])
            ki, kj = quads0 + 3 * i, quads0 + 3 * j
            # Along the line between them now (apart[p_], at hover, if they coincide).
            ex, ey, ez = now[ki] - now[kj], now[ki + 1] - now[kj + 1], now[ki + 2] - now[kj + 2]
            sep_now = math.sqrt(ex * ex + ey * ey + ez * ez)
            if sep_now > 1e-9:
                ex, ey, ez = ex / sep_now, ey / sep_now, ez / sep_now
            else:
                ex, ey, ez = apart[p_, 0], apart[p_, 1], apart[p_, 2]
            sep = (ex * (Y[base + ki] + y_hover[ki] - Y[base + kj] - y_hover[kj])
                   + ey * (Y[base + ki + 1] + y_hover[ki + 1] - Y[base + kj + 1] - y_hover[kj + 1])
                   + ez * (Y[base + ki + 2] + y_hover[ki + 2] - Y[base + kj + 2] - y_hover[kj + 2]))
            dsep = (ex * (D[base + ki] - D[base + kj]) + ey * (D[base + ki + 1] - D[base + kj + 1])
                    + ez * (D[base + ki + 2] - D[base + kj + 2]))
            least = min(reach[p_] + lim[_SPACING], sep_now)
            _check(sep - least, -dsep, _SPACING_FLAG, state)
        for a in range(3):                # the payload's rates, body axes it can turn
            if rate_axes[a] < 0.5 or f >= rate_frames:
                continue
            k = quads0 + 3 * n + a
            # Never beyond the limit, or beyond what braking from now turns it at anyway:
            # the limit keeps the pilot from spinning the payload up; braking's own swing
            # is the backup's and always allowed.
            w, dw = Y[base + k] + y_hover[k], D[base + k]
            most = max(lim[_RATE], abs(w))
            _check(most - w, dw, _RATE_FLAG, state)
            _check(most + w, -dw, _RATE_FLAG, state)
    kappa, binding = state[0], int(state[2])
    if binding >= 0:
        out[4 + binding] = 1.0
    if kappa < 1.0:
        rw, pw = bk[0] + kappa * d0, bk[1] + kappa * d1
        lean = math.sqrt(rw * rw + pw * pw)
        if lean > lim[_LEAN]:
            rw, pw = rw * lim[_LEAN] / lean, pw * lim[_LEAN] / lean
            out[4 + _LEAN_FLAG] = 1.0
        thrust = lim[_HOVER] + bk[2] + kappa * d2
    new_roll, new_pitch = roll, pitch
    if clamped or kappa < 1.0:
        ax, ay = pw, -rw                  # back into the command's yaw frame
        new_pitch, new_roll = c * ax + s * ay, s * ax - c * ay
    if has_prev:                          # lean rate against the last command sent
        dr, dp = new_roll - prev[0], new_pitch - prev[1]
        step = math.sqrt(dr * dr + dp * dp)
        if step > lim[_LEAN_STEP]:
            new_roll = prev[0] + dr * lim[_LEAN_STEP] / step
            new_pitch = prev[1] + dp * lim[_LEAN_STEP] / step
            out[4 + _LEAN_RATE_FLAG] = 1.0
    acted = False
    for k in range(4, flags):
        acted = acted or out[k] > 0.5
    if acted:
        out[0], out[1], out[2], out[3] = new_roll, new_pitch, yaw, thrust
    else:
        out[0], out[1], out[2], out[3] = cmd[0], cmd[1], cmd[2], cmd[3]


@functools.cache
def _compiled_protect():
    """protect_kernel compiled by numba (first call: compile, or load the disk cache)."""
    return jit.compiled(protect_kernel, helpers=(as_modelled, _third_column,
                                                 _check),
                        signature=jit.signature(
                            "void",
                            "ro ro ro b1 ro i8 ro2 ro ro2 ro2 ro2 ro ro2 ro2 ro ro2 ro ro rw rw"))


def _model_args(model):
    """protect_kernel's model arguments, C-contiguous."""
    c = np.ascontiguousarray
    K, m, nz = model.P.shape
    return (c(model.S, float), c(model.x_hover, float), c(model.C, float),
            c(model.P.reshape(K * m, nz), float), c(model.Q.reshape(K * m, 3), float),
            c(model.y_hover, float), c(model.brake, float), c(model.apart, float).reshape(-1, 3),
            c(model.reach, float), c(model.pairs, float).reshape(-1, 2),
            c(model.rate_axes, float))


def protect(cmd, x, previous, model, settings, floor_z, dt, floor_ref=None):
    """(the command to send [roll, pitch, yaw, thrust], which LIMITS acted (floats, 0 or 1),
    the floor references after it (n + 1, m)) for the pilot's ``cmd`` at the measured state
    x (plant layout, quad attitudes) after ``previous`` (the last command sent, or None)
    and the floor references ``floor_ref`` (None: the flight phase's first frame), through
    the compiled protect_kernel: what the Envelope sends. Inside every limit the same
    floats come back."""
    out, seen = np.empty(out_size(model.n)), np.empty(len(x))
    ref = np.full(model.n + 1, NO_FLOOR) if floor_ref is None else np.asarray(floor_ref, float)
    _compiled_protect()(np.asarray(cmd, float), np.asarray(x, float),
                        np.zeros(4) if previous is None else np.asarray(previous, float),
                        previous is not None, ref, model.n, *_model_args(model),
                        pack_limits(settings, model, floor_z, dt), seen, out)
    flags = 4 + len(LIMITS)
    return (tuple(float(v) for v in out[:4]), [float(v) for v in out[4:flags]],
            out[flags:].copy())
