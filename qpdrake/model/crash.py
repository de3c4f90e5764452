"""The crash rules, in one place: simulated flights (sim.monitors.CrashMonitor), the
hardware simulator (link.hwsim) and the plant's own SlackCableMonitor all judge by these.

A flight has crashed when its state is non-finite, the payload or a quad is below the
floor, a quad is tilted past its limit (plus a margin), or a cable has been slack
(tension < 0, where the taut-cable model stops being valid) for longer than allowed.
"""

import numpy as np

from . import dynamics


class CrashRules:
    """Judges one flight's states in time order; keeps how long each cable has been slack.

    params: SystemParams; layout: the StateLayout of the states it is given.
    floor_z (m, world z) or None for no floor rule; tilt_margin_deg (deg past each quad's
    ``max_tilt_deg``) or None for no tilt rule; max_slack_s (s): how long a cable may stay
    slack (0: not at all).
    """

    def __init__(self, params, layout, floor_z=None, tilt_margin_deg=None, max_slack_s=0.0):
        self._p = params.arrays()
        self.layout = layout
        self.floor_z = floor_z
        self._max_tilt = None if tilt_margin_deg is None else np.radians(
            [q.max_tilt_deg + tilt_margin_deg for q in params.quads])
        self.max_slack_s = float(max_slack_s)
        self._slack_since = {}

    def check_state(self, x):
        """Why the state vector ``x`` is a crash (a sentence), or None."""
        if not np.all(np.isfinite(x)):
            return "non-finite state"
        st = self.layout.unpack(x)
        if self.floor_z is not None:
            if st.x0[2] < self.floor_z:
                return f"payload below the floor (z = {st.x0[2]:.3f} m)"
            xq = dynamics.quad_positions(self._p, st)
            for i in np.flatnonzero(xq[:, 2] < self.floor_z):
                return f"quad {i} below the floor (z = {xq[i, 2]:.3f} m)"
        if self._max_tilt is not None:
            tilt = np.arccos(np.clip(st.R[:, 2, 2], -1, 1))
            for i in np.flatnonzero(tilt > self._max_tilt):
                return f"quad {i} tilted {np.degrees(tilt[i]):.1f} deg, past its limit"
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

    def check(self, t, x, tension=None):
        """check_state, then (when tensions are known) check_tension."""
        return self.check_state(x) or (None if tension is None else self.check_tension(t, tension))
