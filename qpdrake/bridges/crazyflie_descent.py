"""The Crazyflie bridge's own descent of one drone: thrust on its vertical speed, the motors
stopped at touchdown (every number from the drone's profile, ``model/crazyflie.py``).

Why not a fixed fraction of the last thrust: that thrust carried the drone's share of a
payload. Flown against hwsim (three Crazyflies, a 23 g triangle), 0.9 of it brought the
payload down at 0.72 m/s; then each drone, its share gone, climbed, lifted the payload
again, and fell from height when the motors stopped on the timer. A fixed thrust cannot be
right both with the payload hanging and after it lands; a sink speed can.

The law, level with the last yaw, each bridge tick (100 Hz) on the newest telemetry:

    e = -descent_speed_mps - vz            (vz: stateEstimate.vz, m/s, z up)
    factor = clamp(1 + kp e + ki I, descent_factor_min, descent_factor_max),  I = int e dt
    thrust units = thrust_units(base_n x factor)

with base_n the ground's last thrust before the descent (its hover thrust, payload share
included). Anti-windup: the integral stands still while the factor is clamped in the
direction e pushes it, and its own term never leaves the clamps.

Gains (kp 0.5 per m/s, ki 0.8 per m): with thrust = m g (1 + u) the speed loop is
s^2 + g kp s + g ki = 0: wn = sqrt(g ki) = 2.8 rad/s, damping g kp / (2 wn) = 0.88, settled
in about 4 / (0.88 wn) = 1.6 s; from a 20 ms log block and the radio (~60 ms in all) it
keeps ~55 deg of phase margin. A drone that loses its 7.7 g share (base 40.2 g, own weight
32.5 g) must fall to factor 0.81: the integral gets there within ~1.6 s without a climb
(tests/test_crazyflie_bridge.py flies that step in 1-D: vz peaks at -0.01 m/s; in hwsim the
sink slows to 0.03 m/s). Softer gains (kp 0.3, ki 0.5) let it climb for 0.7 s; stiffer ones
(kp 1, ki 2) ring once the telemetry is 0.1 s late.

No vz telemetry for ``descent_telemetry_timeout_s``: ``descent_thrust_fraction`` of base_n
(the old law), said once; the law resumes, integral kept, when telemetry returns.

Touchdown stops the motors (the bridge's disarm: zero thrust, the supervisor's disarm):
- the estimate's z under ``touchdown_height_m`` for ``touchdown_hold_s`` (hwsim's floor is
  z = 0 and a quad rests with its centre of mass there; a real one's sits ~0.02 m up) -
  only while the bridge forwards the mocap pose (POSE_FRESH_S): without extpose the
  estimator's z is the last pose (hwsim) or dead reckoning (a real Crazyflie), not a height;
- or |vz| under ``touchdown_still_mps`` for ``touchdown_still_s`` with the factor at its
  lower clamp: asked to sink at the least thrust, it cannot: it is on the floor or on
  something (the payload);
- and ``land_disarm_s`` after the descent began whatever the telemetry says (the backstop).
"""

# The estimate's z is a height only this soon after the bridge forwarded a mocap pose as
# extpose, s (the ground forwards each new mocap frame, 40 Hz in hwsim's runs: ~10 frames).
POSE_FRESH_S = 0.25
# "At the lower clamp": the raw factor within this of it, no unit (the integral stops at
# the clamp, so a vz jitter of 0.05 m/s moves the factor kp x 0.05 around it).
LOW_CLAMP_TOLERANCE = 0.05
# Longest step the integral takes, s (a stalled main loop must not wind it up at once).
MAX_STEP_S = 0.05


class Descent:
    """One bridge descent of one drone (module docstring), from its start to the motors'
    stop; pure: it only computes, on the bridge clock it is given."""

    def __init__(self, profile, base_n, now, tell):
        """``profile``: the CrazyflieProfile; ``base_n``: the last thrust the ground asked,
        N; ``now``: bridge clock, s; ``tell(text)``: says ``text`` to the ground."""
        self.p, self.base_n, self.since, self.tell = profile, max(float(base_n), 0.0), now, tell
        self.units = 0               # the thrust units of the last step
        self.integral = 0.0          # integral of the sink-speed error, m
        self.factor = 1.0            # thrust / base_n of the last step, no unit
        self.on_speed = True         # flying the law (False: the fixed fraction)
        self.said = set()            # the once-per-descent texts already sent
        self._last = now             # bridge clock of the previous step, s
        self._low_since = None       # z under touchdown_height_m since (bridge s)
        self._still_since = None     # not sinking at the lowest thrust since (bridge s)

    def _once(self, key, text):
        """Tell the ground ``text`` the first time ``key`` comes up in this descent."""
        if key not in self.said:
            self.said.add(key)
            self.tell(text)

    def step(self, now, telemetry, pose_at):
        """(thrust units to send, why the motors stop now or None) at ``now`` (bridge s),
        from the link's ``telemetry`` ((Telemetry, bridge s) or None) and ``pose_at``: when
        the bridge last forwarded a mocap pose (bridge s)."""
        p = self.p
        dt = min(max(now - self._last, 0.0), MAX_STEP_S)
        self._last = now
        if now - self.since >= p.land_disarm_s - 1e-9:
            return 0, f"landed: motors stopped after {p.land_disarm_s:g} s of descent"
        if telemetry is None or now - telemetry[1] > p.descent_telemetry_timeout_s + 1e-9:
            self._low_since = self._still_since = None
            if self.on_speed:
                self._once("fixed", f"descent: no vertical speed for "
                           f"{p.descent_telemetry_timeout_s:g} s: flying "
                           f"{p.descent_thrust_fraction:g} of the last thrust")
            self.on_speed = False
            self.units = p.thrust_units(p.descent_thrust_fraction * self.base_n)
            return self.units, None
        if not self.on_speed:
            self._once("speed", f"descent: vertical speed back: sinking at "
                       f"{p.descent_speed_mps:g} m/s")
        self.on_speed = True
        t = telemetry[0]
        lo, hi, kp, ki = p.descent_factor_min, p.descent_factor_max, p.descent_kp, p.descent_ki
        e = -p.descent_speed_mps - t.vz_mps
        raw = 1.0 + kp * e + ki * self.integral
        if not ((raw >= hi and e > 0) or (raw <= lo and e < 0)):
            self.integral += e * dt
        self.integral = min(max(self.integral, (lo - 1.0) / ki), (hi - 1.0) / ki)
        raw = 1.0 + kp * e + ki * self.integral
        self.factor = min(max(raw, lo), hi)
        end = self._touchdown(now, t, raw <= lo + LOW_CLAMP_TOLERANCE,
                              now - pose_at <= POSE_FRESH_S)
        self.units = p.thrust_units(self.base_n * self.factor)
        return self.units, end

    def _touchdown(self, now, t, at_low_clamp, pose_fresh):
        """Why the drone is down (the text the ground gets), or None: its rules run on."""
        p = self.p
        low = pose_fresh and t.z_m < p.touchdown_height_m
        self._low_since = (self._low_since if self._low_since is not None else now) \
            if low else None
        if low and now - self._low_since >= p.touchdown_hold_s - 1e-9:
            return (f"landed: height {t.z_m:.3f} m under {p.touchdown_height_m:g} m for "
                    f"{p.touchdown_hold_s:g} s: motors stopped")
        still = at_low_clamp and abs(t.vz_mps) < p.touchdown_still_mps
        self._still_since = (self._still_since if self._still_since is not None else now) \
            if still else None
        if still and now - self._still_since >= p.touchdown_still_s - 1e-9:
            return (f"landed: not sinking at the least thrust (|vz| under "
                    f"{p.touchdown_still_mps:g} m/s for {p.touchdown_still_s:g} s): motors "
                    "stopped")
        return None
