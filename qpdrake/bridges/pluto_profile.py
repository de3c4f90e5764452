"""A PlutoX's stick mapping: attitude and thrust setpoints <-> MSP_SET_RAW_RC microseconds.

The firmware flies in angle mode: roll and pitch sticks command an angle, the yaw
stick a rate, the throttle stick a thrust. ``hardware/profiles/plutox.yaml`` holds
the numbers and ``hardware/calibration.md`` says how to measure them; the defaults
here are estimates (marked). ``to_sticks`` is what the bridge sends; ``from_sticks``
is its inverse, which the Pluto-speaking simulator uses to fly the plant.
"""

import math
from dataclasses import dataclass

from ..common.yaml_files import load_typed_file
from . import msp


class PlutoProfileError(ValueError):
    """A profile field is wrong; the message names it."""


@dataclass
class PlutoProfile:
    """One drone's MSP stick mapping and limits."""

    # Name shown in logs.
    name: str = "plutox"
    # The drone's MSP-over-TCP address, "IPv4:port".
    address: str = "192.168.4.1:23"
    # MSP_SET_RAW_RC rate, Hz (the stock client sends about 45 Hz; at least 45).
    send_rate_hz: float = 50.0
    # Stick range every channel is clamped to, and the centre, us.
    stick_min_us: int = 1000
    stick_max_us: int = 2000
    center_us: int = 1500
    # AUX4: armed / disarmed, us (the firmware arms on 1300-2100).
    arm_aux4_us: int = 1500
    disarm_aux4_us: int = 1200
    # AUX3: altitude hold off (direct throttle), us.
    althold_off_aux3_us: int = 1000
    # Largest angle the sticks may ask, deg (firmware: 20), and stick per degree, us/deg
    # (estimate: 500 us / 20 deg; calibrate).
    max_angle_deg: float = 20.0
    angle_us_per_deg: float = 25.0
    # Yaw stick per yaw rate, us per deg/s (estimate), and the gain turning a yaw error
    # into a rate, 1/s.
    yaw_rate_us_per_deg_s: float = 2.5
    yaw_p: float = 2.0
    # Throttle: idle, hover, and the most the bridge will send, us; and the thrust fraction
    # (hover thrust / max thrust) at hover (estimates; calibrate with the tethered hover).
    idle_throttle_us: int = 1100
    hover_throttle_us: int = 1550
    hover_thrust_fraction: float = 0.66
    max_throttle_us: int = 1900
    # After arming, the bridge holds the throttle low this long before it follows
    # setpoints (the firmware refuses to arm with the throttle up), s.
    arm_hold_s: float = 0.3
    # Mocap-frame yaw of the drone when its firmware reads heading 0 (its compass's
    # north), deg; the bridge adds it to MSP_ATTITUDE's heading (calibration.md step 2).
    heading_offset_deg: float = 0.0
    # No setpoint from the ground for this long: the bridge lands the drone itself, s
    # (before the firmware's own 0.5 s RC-loss failsafe).
    ground_link_timeout_s: float = 0.3
    # MSP_SET_COMMAND code for land; 0: land by sticks alone (Betaflight: 217 is another command).
    land_command: int = 2
    # A landing of the bridge's own that the ground does not end (the ground lost): disarm
    # the drone after this long, s (down from 2 m at the firmware's 0.3 m/s, with margin;
    # it waits on the floor, motors low, until then).
    land_disarm_s: float = 12.0
    # 1S LiPo: warn below, land below, V.
    vbat_warn_v: float = 3.5
    vbat_land_v: float = 3.3

    def validate(self, where="profile"):
        if not self.send_rate_hz >= 45:
            raise PlutoProfileError(f"{where}.send_rate_hz: must be >= 45 Hz, got "
                                    f"{self.send_rate_hz}")
        if not 1000 <= self.stick_min_us < self.center_us < self.stick_max_us <= 2000:
            raise PlutoProfileError(f"{where}: need 1000 <= stick_min_us < center_us < "
                                    "stick_max_us <= 2000")
        if not self.stick_min_us <= self.idle_throttle_us < self.hover_throttle_us < \
                self.max_throttle_us <= self.stick_max_us:
            raise PlutoProfileError(f"{where}: need stick_min_us <= idle_throttle_us < "
                                    "hover_throttle_us < max_throttle_us <= stick_max_us")
        if not 0 < self.hover_thrust_fraction < 1:
            raise PlutoProfileError(f"{where}.hover_thrust_fraction: must be in (0, 1)")
        if not 0 < self.max_angle_deg <= 20:
            raise PlutoProfileError(f"{where}.max_angle_deg: must be in (0, 20] (the "
                                    "firmware's maximum inclination)")
        for name in ("angle_us_per_deg", "yaw_rate_us_per_deg_s", "yaw_p",
                     "ground_link_timeout_s", "arm_hold_s", "land_disarm_s"):
            if not getattr(self, name) > 0:
                raise PlutoProfileError(f"{where}.{name}: must be positive")
        if not self.ground_link_timeout_s < 0.5:
            raise PlutoProfileError(f"{where}.ground_link_timeout_s: must be below the "
                                    "firmware's 0.5 s RC-loss failsafe")
        def on(us):
            return msp.AUX_ON_LO <= us <= msp.AUX_ON_HI
        if not on(self.arm_aux4_us) or on(self.disarm_aux4_us):
            raise PlutoProfileError(f"{where}: arm_aux4_us must be in {msp.AUX_ON_LO}-"
                                    f"{msp.AUX_ON_HI} and disarm_aux4_us outside it")
        if on(self.althold_off_aux3_us):
            raise PlutoProfileError(f"{where}.althold_off_aux3_us: {self.althold_off_aux3_us} "
                                    "turns altitude hold on; it must be outside "
                                    f"{msp.AUX_ON_LO}-{msp.AUX_ON_HI}")
        return self

    # --- mapping ---------------------------------------------------------------------

    def clamp(self, us):
        return int(round(min(max(us, self.stick_min_us), self.stick_max_us)))

    def throttle_us(self, fraction):
        """Thrust fraction of max -> throttle us (piecewise linear through idle and hover)."""
        f = min(max(fraction, 0.0), 1.0) if math.isfinite(fraction) else 0.0
        h = self.hover_thrust_fraction
        if f <= h:
            us = self.idle_throttle_us + (self.hover_throttle_us - self.idle_throttle_us) * f / h
        else:
            us = self.hover_throttle_us + (self.max_throttle_us - self.hover_throttle_us) * \
                (f - h) / (1.0 - h)
        return self.clamp(min(us, self.max_throttle_us))

    def thrust_fraction(self, throttle_us):
        """Inverse of throttle_us (below idle: no thrust)."""
        us = min(max(throttle_us, self.idle_throttle_us), self.max_throttle_us)
        h = self.hover_thrust_fraction
        if us <= self.hover_throttle_us:
            return h * (us - self.idle_throttle_us) / (self.hover_throttle_us -
                                                       self.idle_throttle_us)
        return h + (1.0 - h) * (us - self.hover_throttle_us) / (self.max_throttle_us -
                                                                self.hover_throttle_us)

    def angle_us(self, angle_rad):
        if not math.isfinite(angle_rad):
            angle_rad = 0.0          # never reached from the wire (decoders refuse it): level
        deg = min(max(math.degrees(angle_rad), -self.max_angle_deg), self.max_angle_deg)
        return self.clamp(self.center_us + deg * self.angle_us_per_deg)

    def angle(self, us):
        return math.radians((us - self.center_us) / self.angle_us_per_deg)

    def yaw_us(self, yaw_setpoint, yaw_measured):
        """Yaw stick for a yaw-rate proportional to the wrapped yaw error (rad)."""
        err = (yaw_setpoint - yaw_measured + math.pi) % (2 * math.pi) - math.pi
        if not math.isfinite(err):
            err = 0.0                # as in angle_us: hold the heading
        rate = math.degrees(self.yaw_p * err)
        return self.clamp(self.center_us - rate * self.yaw_rate_us_per_deg_s)

    def yaw_from_heading(self, heading_deg):
        """The drone's yaw in the mocap's z-up frame (rad) from the firmware's heading
        (deg clockwise from its north)."""
        return math.radians(self.heading_offset_deg - heading_deg)

    def yaw_rate(self, us):
        """Yaw rate (rad/s, z up) the firmware flies for a yaw stick (inverse of yaw_us)."""
        return -math.radians((us - self.center_us) / self.yaw_rate_us_per_deg_s)

    def to_sticks(self, roll, pitch, yaw, thrust_fraction, yaw_measured, armed):
        """The 8 channels [roll, pitch, throttle, yaw, aux1..aux4] (us), all within range.

        Sign conventions: z-up world, FLU body (roll > 0 banks right, pitch > 0 dips the
        nose); MultiWii sticks: roll > centre banks right, pitch > centre dips the nose,
        yaw > centre turns clockwise seen from above."""
        if not armed:
            return [self.center_us, self.center_us, self.stick_min_us, self.center_us,
                    self.stick_min_us, self.stick_min_us, self.althold_off_aux3_us,
                    self.disarm_aux4_us]
        return [self.angle_us(roll), self.angle_us(pitch), self.throttle_us(thrust_fraction),
                self.yaw_us(yaw, yaw_measured), self.stick_min_us, self.stick_min_us,
                self.althold_off_aux3_us, self.arm_aux4_us]


def load_pluto_profile(path):
    """A checked PlutoProfile from YAML; errors name the file and field."""
    return load_typed_file(PlutoProfile, path, PlutoProfileError, "profile").validate(path)


def drone_profiles(hardware, n, served=None):
    """[(PlutoProfile, (host, port) of its PlutoX)] for the n drones of ``hardware``
    (a HardwareSettings): each drone's ``profile`` file (empty: the built-in estimates)
    and ``pluto_address`` (empty: the profile's). The drones one process serves
    (``served`` indices, default all) need distinct addresses; drones bridged from
    different machines may share one (every PlutoX is 192.168.4.1 on its own WiFi).
    Errors name the field."""
    from ..link.mavwire import parse_address
    if len(hardware.drones) != n:
        raise PlutoProfileError(f"hardware.drones: PlutoX drones need one entry per quad "
                                f"(with pluto_address), got {len(hardware.drones)} for {n}")
    out = []
    for i, d in enumerate(hardware.drones):
        where = f"hardware.drones[{i}]"
        profile = load_pluto_profile(d.profile) if d.profile else \
            PlutoProfile().validate(f"{where} (built-in PlutoX profile)")
        field_name = "pluto_address" if d.pluto_address else "profile address"
        address = parse_address(d.pluto_address or profile.address, f"{where}.{field_name}")
        out.append((profile, address))
    addresses = [out[i][1] for i in (range(n) if served is None else served)
                 if 0 <= i < n]
    if len(set(addresses)) != len(addresses):
        raise PlutoProfileError(f"hardware.drones: each PlutoX served by one process needs "
                                f"its own pluto_address, got "
                                f"{[f'{h}:{p}' for h, p in addresses]}")
    return out
