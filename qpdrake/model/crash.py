"""The crash rules, in one place: simulated flights (sim.monitors.CrashMonitor), the
hardware simulator (link.hwsim) and the plant's own SlackCableMonitor all judge by these.

A flight has crashed when its state is non-finite, the payload or a quad is below the
floor, a quad is tilted past its limit (plus a margin), or a cable has been slack
(tension < 0, where the taut-cable model stops being valid) for longer than allowed.
"""

import functools

import numpy as np

from . import jit, kernel, poses
from .poses import FRAME_PER_BODY, measure


def crash_screen(x, rho, length, n, frame, floor_limit, cos_max_tilt):
    """True when state x may break a rule CrashRules.check_state judges: a non-finite
    entry, a body below floor_limit (m, world z; -inf: no floor rule), a quad whose thrust
    axis' vertical component is below cos_max_tilt[i] (-2: no tilt rule). The same
    arithmetic as check_state's, as a scalar loop compiled once: a flight's every logged
    step passes through it, and check_state only words the reason when it says True."""
    for k in range(x.shape[0]):
        if not (abs(x[k]) < np.inf):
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


@functools.cache
def _compiled_screen():
    """crash_screen compiled by numba (first call: compile, or load the disk cache)."""
    return jit.compiled(crash_screen, (measure, poses.rotation),
                        sources=(kernel.__file__, poses.__file__),
                        signature=jit.signature("b1", "ro ro ro i8 rw f8 ro"))


class CrashRules:
    """Judges one flight's states in time order; keeps how long each cable has been slack.

    params: SystemParams; layout: the StateLayout of the states it is given.
    floor_z (m, world z) or None for no floor rule; tilt_margin_deg (deg past each quad's
    ``max_tilt_deg``) or None for no tilt rule; max_slack_s (s): how long a cable may stay
    slack (0: not at all).
    """

    def __init__(self, params, layout, floor_z=None, tilt_margin_deg=None, max_slack_s=0.0,
                 floor_depth=0.0):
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
        self._screen_args = (
            -np.inf if floor_z is None else float(floor_z) - self.floor_depth,
            np.full(self.n, -2.0) if self._cos_max_tilt is None else
            np.ascontiguousarray(self._cos_max_tilt, float))

    def check_state(self, x):
        """Why the state vector ``x`` is a crash (a sentence), or None."""
        if not self.layout.quad_attitudes:
            raise ValueError("CrashRules.check_state: needs states with quad attitudes")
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

    def check_tension(self, t, tension):
        """Why the tensions at time t are a crash (a cable slack too long), or None."""
        for i, _, duration in self.slack(t, tension):
            if duration > self.max_slack_s or self.max_slack_s <= 0:
                return f"cable {i} slack for {duration:.3f} s"
        return None

    def check_slack_durations(self, durations):
        """Why cables slack for ``durations`` (s each, 0 when taut, timed by the caller) are
        a crash, or None."""
        for i, duration in enumerate(durations):
            if duration > 0 and (duration > self.max_slack_s or self.max_slack_s <= 0):
                return f"cable {i} slack for {duration:.3f} s"
        return None

    def check(self, t, x, tension=None):
        """check_state, then (when tensions are known) check_tension."""
        return self.check_state(x) or (None if tension is None else self.check_tension(t, tension))
