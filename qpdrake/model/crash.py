"""The crash rules, in one place: simulated flights (sim.monitors.CrashMonitor), the
hardware simulator (hwsim.server) and the plant's own SlackCableMonitor all judge by these.

A flight has crashed when its state is non-finite, the payload or a quad is below the
floor, a quad is tilted past its limit (plus a margin), a cable has been slack (tension
< 0, where the taut-cable model stops being valid) for longer than allowed, or the
mechanism has run into itself as real drones would (``geometry``):

- two drones' rotor discs overlap (centres closer than the sum of their rotor radii);
- a drone's rotors reach the payload's body (the box of its half extents), unless the drone
  rests on the floor (``REST_M``);
- a drone's rotors reach another drone's taut cable;
- two taut cables touch (closer than ``cable_contact_m``): they have crossed and tangle;
- a drone is less than ``cable_clearance_m`` above its own taut cable's attachment point
  (one not resting on the floor, ``REST_M``): the cable leaves it sideways or from above,
  into its rotors.

Cables are straight only when taut; a slack one's shape is unknown (the model is massless),
so the cable rules judge taut cables only.
"""

import functools
from math import sqrt

import numpy as np

from ..common import jit
from . import kernel, poses
from .kernel import rotation
from .poses import FRAME_PER_BODY, measure

# geometry's out entries, in order (the metrics' closest_approach_m keys).
APPROACHES = ("drone_drone", "drone_payload", "drone_cable", "cable_cable",
              "drone_above_attachment")
GEOMETRY_SIZE = 2 * len(APPROACHES)        # + the pair or drone behind each
# A drone whose centre is less than this above the floor rests on it (m): its rotors are in
# its frame's plane above its legs (the model puts the drone's centre on the floor), and a
# payload lying on the floor beside it meets its frame, not its discs. An attachment point
# that near the floor rests on it: a drone landing beside the payload comes down to it, its
# cable taut along the floor (a lossy hwsim descent: 3.8 cm above it), not into its rotors.
REST_M = 0.02
# Alternating projections between a rotor disc and the payload's box: at most this many,
# stopping when a round moves the pair less than _DISC_TOL_M (m).
_DISC_ROUNDS, _DISC_TOL_M = 64, 1e-7


def _disc_box_gap(c, R, radius, x0, R0, extents):
    """The gap between a drone's rotor disc (centre c, 3; its plane normal to the thrust
    axis, column 3 of the row-major R, 9; radius m) and the payload's box (centre x0, row-major
    R0, half extents), m: their distance when apart, else minus how far the disc's centre's
    sphere reaches into the box (the depth the crash reason words). The disc is flat: a level
    drone 6 cm above the rod lying on the floor, beside its end (a blind descent, its cable
    slack), is 5.85 cm clear of it, where the sphere round its centre reaches into it.
    Alternating projections (disc, box: both convex) converge to the closest pair."""
    nx, ny, nz = R[2], R[5], R[8]
    # The box point nearest the centre: the sphere's gap, and the projections' start.
    bx, by, bz = _box_clamp(c[0], c[1], c[2], x0, R0, extents)
    dx, dy, dz = bx - c[0], by - c[1], bz - c[2]
    sphere = sqrt(dx * dx + dy * dy + dz * dz) - radius
    px, py, pz = c[0], c[1], c[2]
    for _ in range(_DISC_ROUNDS):
        # Onto the disc: drop the normal part, cap the radial one at the radius.
        vx, vy, vz = bx - c[0], by - c[1], bz - c[2]
        vn = vx * nx + vy * ny + vz * nz
        vx, vy, vz = vx - vn * nx, vy - vn * ny, vz - vn * nz
        r = sqrt(vx * vx + vy * vy + vz * vz)
        if r > radius:
            vx, vy, vz = vx * radius / r, vy * radius / r, vz * radius / r
        px, py, pz = c[0] + vx, c[1] + vy, c[2] + vz
        qx, qy, qz = _box_clamp(px, py, pz, x0, R0, extents)
        moved = abs(qx - bx) + abs(qy - by) + abs(qz - bz)
        bx, by, bz = qx, qy, qz
        if moved < _DISC_TOL_M:
            break
    dx, dy, dz = bx - px, by - py, bz - pz
    gap = sqrt(dx * dx + dy * dy + dz * dz)
    return gap if gap > 1e-6 else sphere


def _box_clamp(px, py, pz, x0, R0, extents):
    """The point of the payload's box (centre x0, row-major R0, half extents) nearest p."""
    lx = R0[0] * (px - x0[0]) + R0[3] * (py - x0[1]) + R0[6] * (pz - x0[2])
    ly = R0[1] * (px - x0[0]) + R0[4] * (py - x0[1]) + R0[7] * (pz - x0[2])
    lz = R0[2] * (px - x0[0]) + R0[5] * (py - x0[1]) + R0[8] * (pz - x0[2])
    lx = min(max(lx, -extents[0]), extents[0])
    ly = min(max(ly, -extents[1]), extents[1])
    lz = min(max(lz, -extents[2]), extents[2])
    return (x0[0] + R0[0] * lx + R0[1] * ly + R0[2] * lz,
            x0[1] + R0[3] * lx + R0[4] * ly + R0[5] * lz,
            x0[2] + R0[6] * lx + R0[7] * ly + R0[8] * lz)


def _segment_distance(p1, q1, p2, q2):
    """Distance between segments p1-q1 and p2-q2 (3-vectors), m (the closest points'
    parameters clamped to [0, 1], Ericson's Real-Time Collision Detection, 5.1.9)."""
    d1x, d1y, d1z = q1[0] - p1[0], q1[1] - p1[1], q1[2] - p1[2]
    d2x, d2y, d2z = q2[0] - p2[0], q2[1] - p2[1], q2[2] - p2[2]
    rx, ry, rz = p1[0] - p2[0], p1[1] - p2[1], p1[2] - p2[2]
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    c = d1x * rx + d1y * ry + d1z * rz
    b = d1x * d2x + d1y * d2y + d1z * d2z
    denom = a * e - b * b
    s = 0.0
    if denom > 1e-18 * a * e:
        s = min(max((b * f - c * e) / denom, 0.0), 1.0)
    t = (b * s + f) / e
    if t < 0.0:
        t = 0.0
        s = min(max(-c / a, 0.0), 1.0)
    elif t > 1.0:
        t = 1.0
        s = min(max((b - c) / a, 0.0), 1.0)
    dx = rx + d1x * s - d2x * t
    dy = ry + d1y * s - d2y * t
    dz = rz + d1z * s - d2z * t
    return sqrt(dx * dx + dy * dy + dz * dz)


def _point_segment_distance(p, a, b):
    """Distance from point p to the segment a-b (3-vectors), m."""
    dx, dy, dz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    px, py, pz = p[0] - a[0], p[1] - a[1], p[2] - a[2]
    along = dx * dx + dy * dy + dz * dz
    t = 0.0 if along <= 0.0 else min(max((px * dx + py * dy + pz * dz) / along, 0.0), 1.0)
    ex, ey, ez = px - t * dx, py - t * dy, pz - t * dz
    return sqrt(ex * ex + ey * ey + ez * ez)


def geometry(x, rho, length, radius, extents, n, rest_z, out):
    """out (GEOMETRY_SIZE) = how close the mechanism in state x (StateLayout with quad
    attitudes, either cable mode) comes to running into itself, m, in APPROACHES order:
    the smallest gap between two drones' rotor discs, between a rotor disc (flat,
    _disc_box_gap) and the payload's box, between a rotor disc and another drone's taut
    cable, between two taut cables (attached at distinct points), and the lowest height of
    a drone above its own taut cable's attachment point (inf where there is no such pair);
    then who: the drones of the first, the drone of the second, the drone and cable of the
    third, the cables of the fourth, the drone of the fifth (i + n j for a pair; -1 for
    none). rho (3n), length (n), radius (n, the rotor radii) and extents (3, the payload's
    half extents), m. A drone whose centre is at or below rest_z (m, world z; -inf: none)
    rests on the floor and its rotors are not judged against the payload, nor a drone's
    height above an attachment point resting there (REST_M)."""
    iq0 = 3 + 3 * n
    R, Ri = np.empty(9), np.empty(9)
    rotation(x, iq0, R)
    attach = np.empty((n, 3))
    quad = np.empty((n, 3))
    taut = np.empty(n, dtype=np.bool_)
    for i in range(n):
        sx, sy, sz = x[3 + 3 * i], x[4 + 3 * i], x[5 + 3 * i]
        norm = sqrt(sx * sx + sy * sy + sz * sz)
        taut[i] = norm >= 1.0 - 1e-6
        inv = 1.0 / max(norm, 1.0)
        for a in range(3):
            attach[i, a] = x[a] + R[3 * a] * rho[3 * i] + R[3 * a + 1] * rho[3 * i + 1] + \
                R[3 * a + 2] * rho[3 * i + 2]
            quad[i, a] = attach[i, a] - length[i] * x[3 + 3 * i + a] * inv
    for k in range(GEOMETRY_SIZE):
        out[k] = np.inf if k < len(APPROACHES) else -1.0
    for i in range(n):
        for j in range(i + 1, n):
            dx, dy, dz = quad[i, 0] - quad[j, 0], quad[i, 1] - quad[j, 1], quad[i, 2] - quad[j, 2]
            gap = sqrt(dx * dx + dy * dy + dz * dz) - radius[i] - radius[j]
            if gap < out[0]:
                out[0], out[5] = gap, i + n * j
        if quad[i, 2] > rest_z:             # the rotor disc against the payload's box
            rotation(x, iq0 + 4 + 4 * i, Ri)
            gap = _disc_box_gap(quad[i], Ri, radius[i], x, R, extents)
            if gap < out[1]:
                out[1], out[6] = gap, i
        if taut[i] and attach[i, 2] > rest_z:    # (on the floor the drone lands beside it)
            height = quad[i, 2] - attach[i, 2]
            if height < out[4]:
                out[4], out[9] = height, i
        for j in range(n):
            if j == i or not taut[j]:
                continue
            gap = _point_segment_distance(quad[i], quad[j], attach[j]) - radius[i]
            if gap < out[2]:
                out[2], out[7] = gap, i + n * j
            if j > i and taut[i]:
                ax, ay, az = attach[i, 0] - attach[j, 0], attach[i, 1] - attach[j, 1], \
                    attach[i, 2] - attach[j, 2]
                if ax * ax + ay * ay + az * az < 1e-18:
                    continue         # cables meeting at one attachment point do so by design
                gap = _segment_distance(quad[i], attach[i], quad[j], attach[j])
                if gap < out[3]:
                    out[3], out[8] = gap, i + n * j


def crash_screen(x, rho, length, n, frame, floor_limit, cos_max_tilt, radius, extents,
                 rest_z, limits, near):
    """True when state x may break a rule CrashRules.judge_state judges: a non-finite
    entry, a body below floor_limit (m, world z; -inf: no floor rule), a quad whose thrust
    axis' vertical component is below cos_max_tilt[i] (-2: no tilt rule), or a closest
    approach (``geometry``, into ``near``) below its limit (limits: 5, m, APPROACHES
    order; -inf: no such rule; rest_z as geometry's). The same arithmetic as judge_state's,
    as a scalar loop compiled once: a flight's every logged step passes through it, and
    judge_state only words the reason when it says True."""
    for k in range(x.shape[0]):
        if not (abs(x[k]) < np.inf):
            return True
    geometry(x, rho, length, radius, extents, n, rest_z, near)
    for k in range(len(limits)):
        if near[k] < limits[k]:
            return True
    measure(x, rho, length, n, frame)
    for b in range(n + 1):
        if frame[FRAME_PER_BODY * b + 2] < floor_limit:
            return True
    for i in range(n):
        k = FRAME_PER_BODY * (i + 1) + 3
        w, a, b, c = frame[k], frame[k + 1], frame[k + 2], frame[k + 3]
        if 1.0 - 2.0 * (a * a + b * b) / (w * w + a * a + b * b + c * c) < cos_max_tilt[i]:
            return True
    return False


def rest_height(floor_z):
    """geometry's rest_z for a floor at floor_z (m, world z; None: no floor, -inf)."""
    return -np.inf if floor_z is None else float(floor_z) + REST_M


@functools.cache
def _compiled_screen():
    """crash_screen compiled by numba (first call: compile, or load the disk cache)."""
    return jit.compiled(crash_screen, (measure, poses.rotation, geometry, _segment_distance,
                                       _point_segment_distance, _disc_box_gap, _box_clamp),
                        sources=(kernel.__file__, poses.__file__),
                        signature=jit.signature("b1", "ro ro ro i8 rw f8 ro ro ro f8 ro rw"))


@functools.cache
def compiled_geometry():
    """geometry compiled by numba (the metrics' closest approaches run it every frame)."""
    return jit.compiled(geometry, (poses.rotation, _segment_distance, _point_segment_distance,
                                   _disc_box_gap, _box_clamp),
                        sources=(kernel.__file__,),
                        signature=jit.signature("void", "ro ro ro ro ro i8 f8 rw"))


class CrashRules:
    """Judges one flight's states in time order; keeps how long each cable has been slack.

    params: SystemParams; layout: the StateLayout of the states it is given.
    floor_z (m, world z) or None for no floor rule; tilt_margin_deg (deg past each quad's
    ``max_tilt_deg``) or None for no tilt rule; max_slack_s (s): how long a cable may stay
    slack (0: not at all); cable_contact_m and cable_clearance_m (m, module docstring) or
    None: without them, and with ``collisions`` False, the mechanism's running into itself
    is not judged (a bare plant's slack monitor).
    """

    def __init__(self, params, layout, floor_z=None, tilt_margin_deg=None, max_slack_s=0.0,
                 floor_depth=0.0, collisions=False, cable_contact_m=None,
                 cable_clearance_m=None):
        self._p = params.arrays()
        self.layout = layout
        self.n = params.n
        self._rho = np.ascontiguousarray(self._p["rho"], float).ravel()
        self._l = np.ascontiguousarray(self._p["l"], float)
        self._frame = np.empty(poses.frame_size(self.n))
        self._measure = poses.compiled()[0]
        self.floor_z = floor_z
        # How far below floor_z a body may be (m): 0 without floor contact; with it, the
        # depth a body sinks landing at the fastest allowed speed (FloorContact.crash_depth).
        self.floor_depth = float(floor_depth)
        self._cos_max_tilt = None if tilt_margin_deg is None else np.cos(np.radians(
            [q.max_tilt_deg + tilt_margin_deg for q in params.quads]))
        self.max_slack_s = float(max_slack_s)
        self._slack_since = {}
        self._screen = _compiled_screen()
        self._geometry = compiled_geometry()
        off = -np.inf
        # The closest approaches' limits (m, APPROACHES order); -inf: not judged.
        self.limits = np.array([0.0, 0.0, 0.0,
                                off if cable_contact_m is None else float(cable_contact_m),
                                off if cable_clearance_m is None else float(cable_clearance_m)])
        if not collisions:
            self.limits[:3] = off
        self._radius = np.ascontiguousarray([q.rotor_radius for q in params.quads], float)
        self._extents = np.ascontiguousarray(params.payload.half_extents, float)
        self._near = np.empty(GEOMETRY_SIZE)
        self._rest_z = rest_height(floor_z)
        self._screen_args = (
            -np.inf if floor_z is None else float(floor_z) - self.floor_depth,
            np.full(self.n, -2.0) if self._cos_max_tilt is None else
            np.ascontiguousarray(self._cos_max_tilt, float), self._radius, self._extents,
            self._rest_z, self.limits, self._near)

    def approaches(self, x):
        """The closest approaches of state x (m, APPROACHES order, ``geometry``), a new array."""
        self._geometry(np.ascontiguousarray(x, float), self._rho, self._l, self._radius,
                       self._extents, self.n, self._rest_z, self._near)
        return self._near[:len(APPROACHES)].copy()

    def judge_state(self, x):
        """Why the state vector ``x`` is a crash (a sentence), or None."""
        if not self.layout.quad_attitudes:
            raise ValueError("CrashRules.judge_state: needs states with quad attitudes")
        x = np.ascontiguousarray(x, float)
        if not self._screen(x, self._rho, self._l, self.n, self._frame, *self._screen_args):
            return None
        if not np.isfinite(x).all():
            return "non-finite state"
        # Every body's pose in one compiled call: this runs at every logged step.
        self._measure(x, self._rho, self._l, self.n, self._frame)
        body = self._frame.reshape(self.n + 1, poses.FRAME_PER_BODY)
        if self.floor_z is not None:
            z = body[:, 2]
            limit = self.floor_z - self.floor_depth
            what = "hit the floor too fast, sank to" if self.floor_depth > 0 else "below the floor,"
            if z[0] < limit:
                return f"payload {what} z = {z[0]:.4f} m"
            for i in np.flatnonzero(z[1:] < limit):
                return f"quad {i} {what} z = {z[i + 1]:.4f} m"
        if self._cos_max_tilt is not None:
            # The thrust axis' vertical component R_i[2, 2] from the quaternion.
            w, a, b, c = body[1:, 3], body[1:, 4], body[1:, 5], body[1:, 6]
            up = 1.0 - 2.0 * (a * a + b * b) / (w * w + a * a + b * b + c * c)
            for i in np.flatnonzero(up < self._cos_max_tilt):
                tilt = np.degrees(np.arccos(np.clip(up[i], -1.0, 1.0)))
                return f"quad {i} tilted {tilt:.1f} deg, past its limit"
        return self._collision(x)

    def _collision(self, x):
        """The first rule of the mechanism running into itself that x breaks, worded."""
        near = self.approaches(x)
        who = self._near[len(APPROACHES):].astype(int)
        n = self.n
        pair = lambda k: (who[k] % n, who[k] // n)        # noqa: E731
        if near[0] < self.limits[0]:
            i, j = pair(0)
            return f"quads {i} and {j} collided: their rotor discs overlap by {-near[0]:.3f} m"
        if near[1] < self.limits[1]:
            return f"quad {who[1]}'s rotors hit the payload ({-near[1]:.3f} m into its box)"
        if near[2] < self.limits[2]:
            i, j = pair(2)
            return f"quad {i}'s rotors hit cable {j} ({-near[2]:.3f} m into the rotor disc)"
        if near[3] < self.limits[3]:
            i, j = pair(3)
            return f"cables {i} and {j} crossed ({near[3]:.4f} m apart)"
        if near[4] < self.limits[4]:
            return (f"quad {who[4]} only {near[4]:.3f} m above its own cable's attachment "
                    f"point (less than {self.limits[4]:g} m): its cable is in its rotors")
        return None

    def slack(self, t, tension):
        """Update the slack timers at time t (s) from the tensions (N); returns
        [(cable index, tension, seconds slack so far)] for the cables slack now."""
        now = []
        for i, Ti in enumerate(tension):
            if Ti < 0:
                since = self._slack_since.setdefault(i, t)
                now.append((i, float(Ti), t - since))
            else:
                self._slack_since.pop(i, None)
        return now

    def judge_tension(self, t, tension):
        """Why the tensions at time t are a crash (a cable slack too long), or None."""
        for i, _, duration in self.slack(t, tension):
            if duration > self.max_slack_s or self.max_slack_s <= 0:
                return f"cable {i} slack for {duration:.3f} s"
        return None

    def judge_slack_durations(self, durations):
        """Why cables slack for ``durations`` (s each, 0 when taut, timed by the caller) are
        a crash, or None."""
        for i, duration in enumerate(durations):
            if duration > 0 and (duration > self.max_slack_s or self.max_slack_s <= 0):
                return f"cable {i} slack for {duration:.3f} s"
        return None

