"""Ground-side safety: what may be sent to the drones, and what happens when things go wrong.

It is tighter than every firmware on purpose: the firmware's own failsafes (a
Pluto holds throttle 1300 after 0.5 s without commands) are a last resort.

- Two-step arming: ``request_arm`` then ``confirm_arm`` within a window; nothing
  arms otherwise.
- Watchdog, per drone: a pose older than ``pose_timeout_s`` (any body: the
  controllers need all of them) or a drone silent for ``link_timeout_s`` starts a
  controlled descent of *every* drone (they share one payload), then disarms.
- Controlled descent, in two stages, to the floor:
  1. the payload comes down: level attitude, yaw held; thrust from each drone's hover
     share, corrected while poses are fresh on the payload's sink rate and on the drone's
     height above the payload against what it was when the descent began (its formation,
     ``formation_frequency_hz``), a fixed fraction below hover when they are not. The
     formation term is why the payload stays as it was: with one factor for every drone
     their difference in height was left to drift, any imbalance of thrust (a weak motor,
     a lost command) grew into it, and on a lossy link the rod turned on end into a rotor;
  2. once the payload rests (below ``touchdown_height_m``), each drone comes down on its
     own weight, corrected on its own sink rate, its cable slackening, and is disarmed
     when it is down (below ``drone_touchdown_height_m``).
  Every drone is disarmed after ``max_descent_s`` whatever happens. Without fresh poses
  the thrust is a fixed fraction below hover, and below each drone's own weight after
  half of ``max_descent_s``. Without the drones' heights (callers that pass only the
  payload's) the payload's touchdown disarms all.
- Emergency stop: latched; every drone is disarmed (forced) at once and stays so.
- Clamps before packing: tilt within ``max_tilt_deg``, thrust within
  [0, ``max_thrust_fraction``]; a non-finite command is never sent (it starts a
  descent instead).

Every action is logged once, with its wall time, flight time and reason.
"""

import logging
import math
import time
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from scipy.optimize import brentq

log = logging.getLogger("qpdrake.safety")


class Mode(IntEnum):
    """A drone's mode as the ground station sees it (its value is on the health port)."""

    DISARMED = 0
    ARMING = 1        # arm requested and confirmed, waiting for the drone's heartbeat
    FLYING = 2
    DESCENDING = 3
    LANDED = 4        # disarmed after a descent
    STOPPED = 5       # disarmed by the emergency stop


@dataclass
class SafetyEvent:
    """One logged action."""

    wall_s: float          # seconds since the supervisor started
    flight_s: float        # the ground diagram's time, s (nan before the flight)
    unix_s: float          # time.time() when it happened, s (to line up with other logs)
    drone: int             # quad index, or -1 for all
    action: str
    reason: str

    def line(self):
        who = "all drones" if self.drone < 0 else f"drone {self.drone}"
        when = "before take-off" if math.isnan(self.flight_s) else \
            f"flight {self.flight_s:7.3f} s"
        return f"[{self.wall_s:8.3f} s | {when}] {who}: {self.action} ({self.reason})"


class SafetySupervisor:
    """The rules above, for n drones. ``hover_thrust`` (n, N) and ``max_thrust`` (n, N)
    come from the parameters; ``clock`` is a monotonic wall clock in seconds."""

    def __init__(self, settings, hover_thrust, max_thrust, max_firmware_tilt_deg, clock,
                 weight=None):
        """weight (n, N): each drone's own weight, what it holds once the payload rests
        (default: its hover thrust, so stage 2 of the descent is as stage 1)."""
        self.s = settings
        self.n = len(hover_thrust)
        self.hover = np.asarray(hover_thrust, float)
        self.weight = self.hover if weight is None else np.asarray(weight, float)
        self.payload_down = False       # stage 2 of a descent: the payload rests
        self.max_thrust = np.asarray(max_thrust, float)
        self.max_tilt = math.radians(min(settings.max_tilt_deg, *max_firmware_tilt_deg))
        self.clock = clock
        self._t0 = clock()
        self.modes = [Mode.DISARMED] * self.n
        self.events = []
        self.estop = False
        self._arm_requested = None
        self._descent_since = None
        self._formation = [math.nan] * self.n   # each drone's height above the payload, m
        self._last_yaw = np.zeros(self.n)
        self._reasons = set()
        self.flight_time = math.nan

    # --- log ----------------------------------------------------------------------

    def record(self, drone, action, reason, once=True):
        """Log an action; with ``once`` a repeat of the same (drone, action, reason) is not."""
        key = (drone, action, reason)
        if once and key in self._reasons:
            return
        self._reasons.add(key)
        event = SafetyEvent(self.clock() - self._t0, self.flight_time, time.time(), drone,
                            action, reason)
        self.events.append(event)
        log.warning(event.line())

    # --- arming -----------------------------------------------------------------------

    def request_arm(self):
        """Arming, step 1 of 2."""
        if self.estop:
            self.record(-1, "arm refused", "emergency stop is latched")
            return False
        self._arm_requested = self.clock()
        self.record(-1, "arm requested", "step 1 of 2; confirm within "
                    f"{self.s.arm_confirm_window_s:g} s", once=False)
        return True

    def confirm_arm(self):
        """Arming, step 2 of 2: returns True if the drones may now be armed."""
        now = self.clock()
        if self.estop or self._arm_requested is None:
            self.record(-1, "arm refused", "no arm request" if not self.estop
                        else "emergency stop is latched", once=False)
            return False
        if now - self._arm_requested > self.s.arm_confirm_window_s:
            self._arm_requested = None
            self.record(-1, "arm refused", "confirmation came too late", once=False)
            return False
        self.modes = [Mode.ARMING] * self.n
        self.record(-1, "arm confirmed", "step 2 of 2", once=False)
        return True

    def drone_reports(self, i, armed):
        """The drone's heartbeat said armed / not armed."""
        if armed and self.modes[i] == Mode.ARMING:
            self.modes[i] = Mode.FLYING
            self.record(i, "armed", "heartbeat confirms")
        elif not armed and self.modes[i] in (Mode.FLYING, Mode.DESCENDING):
            self.record(i, "disarmed by the drone", "its heartbeat says disarmed")

    # --- watchdog and stops -------------------------------------------------------------

    def emergency_stop(self, reason):
        if not self.estop:
            self.estop = True
            self.modes = [Mode.STOPPED] * self.n
            self.record(-1, "EMERGENCY STOP: disarm", reason)

    def start_descent(self, reason):
        """Controlled descent of every flying drone (no-op if one is already under way)."""
        if self.estop:
            return
        changed = False
        for i, m in enumerate(self.modes):
            if m in (Mode.FLYING, Mode.ARMING):
                self.modes[i] = Mode.DESCENDING
                changed = True
        if changed:
            self._descent_since = self.clock()
            self._formation = [math.nan] * self.n     # taken at the first fresh poses
            self.payload_down = False
            self.record(-1, "controlled descent", reason)

    def watchdog(self, pose_ages, link_ages, body_names):
        """Check frame and link ages (s); start a descent if any is too old."""
        for age, name in zip(pose_ages, body_names):
            if age > self.s.pose_timeout_s:
                self.start_descent(f"pose of {name} is {age * 1e3:.0f} ms old "
                                   f"(limit {self.s.pose_timeout_s * 1e3:.0f} ms)")
                break
        for i, age in enumerate(link_ages):
            if age > self.s.link_timeout_s:
                self.start_descent(f"drone {i} silent for {age * 1e3:.0f} ms "
                                   f"(limit {self.s.link_timeout_s * 1e3:.0f} ms)")
                break

    def check_descent(self, payload_height, poses_fresh, drone_heights=None):
        """Heights above the floor (m): the payload's, and each drone's (None: unknown).
        Stage 2 once the payload is down; disarm each drone when it is down, and every
        one after the descent's time limit."""
        if self._descent_since is None:
            return
        if self.clock() - self._descent_since > self.s.max_descent_s:
            self._land(range(self.n), f"descent time limit {self.s.max_descent_s:g} s")
            return
        if not poses_fresh:
            return
        if not self.payload_down and payload_height < self.s.touchdown_height_m:
            if drone_heights is None:
                self._land(range(self.n), f"payload touched down (z = {payload_height:.3f} m)")
                return
            self.payload_down = True
            self.record(-1, "descend on own weight",
                        f"payload touched down (z = {payload_height:.3f} m)")
        if self.payload_down and drone_heights is not None:
            down = [i for i, h in enumerate(drone_heights)
                    if h < self.s.drone_touchdown_height_m and self.modes[i] == Mode.DESCENDING]
            for i in down:
                self._land([i], f"touched down (z = {drone_heights[i]:.3f} m)")

    def _land(self, drones, why):
        """Disarm the descending drones among ``drones`` after a descent; log it once."""
        landed = [i for i in drones if self.modes[i] == Mode.DESCENDING]
        for i in landed:
            self.modes[i] = Mode.LANDED
        if landed:
            self.record(-1 if len(landed) == self.n or len(landed) > 1 else landed[0],
                        "disarm", why)

    def land_now(self, why):
        """Disarm every flying drone as landed (the take-off and landing phases put them
        on the floor themselves)."""
        if self.estop:
            return
        landed = False
        for i, m in enumerate(self.modes):
            if m in (Mode.FLYING, Mode.DESCENDING):
                self.modes[i] = Mode.LANDED
                landed = True
        if landed:
            self.record(-1, "disarm", why)

    def all_down(self):
        """True once no drone is armed or arming any more (landed, stopped or never armed)."""
        return all(m in (Mode.DISARMED, Mode.LANDED, Mode.STOPPED) for m in self.modes)

    def armed(self, i):
        """Should drone i be armed now."""
        return self.modes[i] in (Mode.ARMING, Mode.FLYING, Mode.DESCENDING)

    # --- the command to send ----------------------------------------------------------

    def shape(self, i, command, sink_rate, poses_fresh, own_rate=math.nan, above=math.nan,
              above_rate=math.nan):
        """(roll, pitch, yaw, thrust fraction) to send to drone i, or None (send a disarm).

        ``command`` is the controllers' [roll, pitch, yaw (rad), thrust (N)];
        ``sink_rate`` the measured vertical speed of the payload (m/s, up positive);
        ``own_rate`` drone i's own (stage 2 of a descent); ``above`` its height above the
        payload's centre (m) and ``above_rate`` that height's rate (m/s), what stage 1 holds
        (nan: unknown, the payload's sink rate alone)."""
        mode = self.modes[i]
        if not self.armed(i):
            return None
        command = np.asarray(command, dtype=float)
        if mode != Mode.DESCENDING and not np.all(np.isfinite(command)):
            self.start_descent(f"non-finite command for drone {i} from the controllers")
            mode = self.modes[i]
        if mode == Mode.DESCENDING:
            # Stage 2 (the payload rests): the drone's own weight on its own sink rate.
            own = self.payload_down and math.isfinite(own_rate)
            rate, base = (own_rate, self.weight[i]) if own else (sink_rate, self.hover[i])
            if poses_fresh and math.isfinite(rate):
                accel = self.s.descent_gain * (-self.s.descent_speed_mps - rate)
                if not own and math.isfinite(above) and math.isfinite(above_rate):
                    if not math.isfinite(self._formation[i]):
                        self._formation[i] = above
                    # Stage 1: a spring and damper on the drone's height above the payload,
                    # critically damped at formation_frequency_hz.
                    w = 2.0 * math.pi * self.s.formation_frequency_hz
                    accel += -w * w * (above - self._formation[i]) - 2.0 * w * above_rate
                factor = 1.0 + accel / 9.81
                factor = min(max(factor, 0.85), 1.1)
            else:
                factor = 1.0 - self.s.blind_thrust_drop
                # Blind, nobody sees the payload land: after half the time limit it is down
                # from any height a lab flies (1.2 m at 3 % below hover takes ~3 s), so the
                # drones come down on their own weight and rest on the floor by the limit.
                if self.clock() - self._descent_since > self.s.max_descent_s / 2:
                    base = self.weight[i]
            roll, pitch, yaw, thrust = 0.0, 0.0, self._last_yaw[i], base * factor
        else:
            roll, pitch, yaw, thrust = command
            self._last_yaw[i] = yaw
        return (*self.clamp_tilt(roll, pitch), float(yaw),
                self.clamp_thrust(i, thrust))

    def clamp_tilt(self, roll, pitch):
        """Roll and pitch scaled down together so the tilt (cos = cos r cos p) is within limit."""
        roll = min(max(roll, -self.max_tilt), self.max_tilt)
        pitch = min(max(pitch, -self.max_tilt), self.max_tilt)
        cos_limit = math.cos(self.max_tilt)
        if math.cos(roll) * math.cos(pitch) < cos_limit:
            # The tilt of (k roll, k pitch) grows with k: find the k on the limit.
            k = brentq(lambda k: math.cos(k * roll) * math.cos(k * pitch) - cos_limit, 0.0, 1.0,
                       xtol=1e-12)
            roll, pitch = roll * k * (1 - 1e-9), pitch * k * (1 - 1e-9)
        return float(roll), float(pitch)

    def clamp_thrust(self, i, thrust):
        """Thrust (N) as a fraction of drone i's maximum, within [0, max_thrust_fraction]."""
        return float(min(max(thrust / self.max_thrust[i], 0.0), self.s.max_thrust_fraction))
