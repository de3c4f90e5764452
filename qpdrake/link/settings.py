"""Scenario fields for real links: ``hardware`` (the ground side) and ``hwsim`` (the simulator).

Addresses are "IPv4:port" strings. Defaults put everything on loopback with one
port per drone, so ``vehicles: hardware`` plus ``qpdrake hwsim`` works with no
other change; a lab edits the addresses (hardware/ has examples).
"""

import ipaddress
from dataclasses import dataclass, field


class LinkConfigError(ValueError):
    """A network address, key file or link setting is wrong; the message names it."""


def parse_address(text, where):
    """("host", port) from "host:port"; LinkConfigError naming ``where`` if malformed."""
    host, sep, port = str(text).rpartition(":")
    try:
        ipaddress.ip_address(host)
        port = int(port)
        if not sep or not 0 < port < 65536:
            raise ValueError
    except ValueError:
        raise LinkConfigError(f"{where}: expected 'IPv4:port' like '127.0.0.1:14550', "
                              f"got {text!r}") from None
    return host, port


@dataclass
class LinkRates:
    """The ground station's timing, shared by simulated and hardware vehicles."""

    # Rate of attitude commands to every drone, Hz.
    command_rate_hz: float = 100.0
    # Time from a mocap frame to the commands computed from it being sent, s.
    compute_delay_s: float = 0.002
    # Motion-capture frame rate, Hz.
    mocap_rate_hz: float = 100.0


@dataclass
class DroneLink:
    """One drone on the wire."""

    # Where the drone (or its bridge) listens for setpoints, "IPv4:port".
    address: str = ""
    # Its MAVLink system id (1..254, unique).
    system_id: int = 0
    # PlutoX drones only (``qpdrake pluto-bridge``): the drone profile YAML (stick mapping,
    # limits; hardware/profiles/plutox.yaml; relative paths from the scenario file's folder;
    # empty = the built-in PlutoX estimates), and the PlutoX's MSP-over-TCP address,
    # "IPv4:port" (empty = the profile's ``address``). hwsim's Pluto mode listens there.
    profile: str = ""
    pluto_address: str = ""
    # Crazyflie drones only (``qpdrake crazyflie-bridge``): the drone's cflib URI, e.g.
    # "radio://0/80/2M/E7E7E7E7E1" (Crazyradio) or "udp://127.0.0.1:19850" (hwsim, which
    # listens there); empty = udp://127.0.0.1:(19850 + i). ``profile`` then names a
    # Crazyflie profile (model/crazyflie.py: a built-in name or a YAML path; empty = the
    # scenario's system.quad).
    crazyflie_uri: str = ""

    def uri(self, i):
        """This drone's cflib URI, the default filled in."""
        return self.crazyflie_uri or f"udp://127.0.0.1:{19850 + i}"


@dataclass
class HardwareSettings:
    """The ground station's side of the link and its safety limits (``vehicles: hardware``)."""

    # Where the ground station listens, "IPv4:port".
    ground_address: str = "127.0.0.1:14550"
    # One entry per quad, in quad order; empty: 127.0.0.1:14561 + i, system id 1 + i.
    drones: list[DroneLink] = field(default_factory=list)
    # Where mocap poses come from, "IPv4:port", and the mocap's MAVLink system id.
    mocap_address: str = "127.0.0.1:14570"
    mocap_system_id: int = 250
    # MAVLink 2 signing (on by default) and the key file (64 hex digits, mode 600; never in
    # the repository). A relative path is taken from the scenario file's folder.
    signing: bool = True
    key_file: str = ""
    # Signed frames may arrive this late (out of order) and still be accepted, once each, s;
    # 0 is MAVLink's strict rule (link/mavwire.py says why the window).
    replay_window_s: float = 0.2
    # Allow listening on non-loopback addresses (a real lab network).
    allow_network: bool = False
    # Send each drone its own mocap pose (ATT_POS_MOCAP) once per frame on its link: a
    # Crazyflie's estimator needs it (the bridge passes it on as extpose).
    forward_poses: bool = False
    # Watchdog: pose frames older than this -> controlled descent, s.
    pose_timeout_s: float = 0.1
    # Watchdog: no frame at all from a drone for this long -> controlled descent, s.
    link_timeout_s: float = 0.3
    # Controlled descent: target sink rate while poses are fresh, m/s, and its gain, 1/s.
    descent_speed_mps: float = 0.3
    descent_gain: float = 3.0
    # ... and how fast each drone holds its height above the payload while the payload
    # comes down (link/safety.py: the payload stays level), Hz (0: not held).
    formation_frequency_hz: float = 0.6
    # Controlled descent without fresh poses: thrust this fraction below hover.
    blind_thrust_drop: float = 0.03
    # The payload is down when this low (poses fresh): its centre-of-mass height above the
    # floor when it rests there, m; the drones then descend on their own weight ...
    touchdown_height_m: float = 0.05
    # ... and each is disarmed when its own height above the floor is below this, m ...
    drone_touchdown_height_m: float = 0.02
    # ... or all of them after this long descending, whatever happens, s.
    max_descent_s: float = 12.0
    # Ground-side clamps, tighter than any firmware: tilt, deg, and thrust, fraction of max.
    max_tilt_deg: float = 15.0
    max_thrust_fraction: float = 0.9
    # How long to wait for every drone's heartbeat and every body's pose before arming, s.
    connect_timeout_s: float = 5.0
    # Two-step arming: "prompt" asks on the terminal twice; "auto" does both steps itself
    # (rehearsals against hwsim and tests only).
    arming: str = "prompt"
    # The second arming step must come within this long of the first, s.
    arm_confirm_window_s: float = 10.0
    # Heartbeat rate of the ground station, Hz.
    heartbeat_hz: float = 2.0
    # SCHED_FIFO priority (1..99) the realtime loops on the lab's machines ask for while
    # they run: the ground's link loop, hwsim and the bridges; 0: the OS's ordinary
    # scheduling. Refused without root, CAP_SYS_NICE or an rtprio limit, which each loop
    # says once before running at ordinary priority (sim/realtime.py says why).
    realtime_priority: int = 10

    def drone(self, i):
        """Drone i's entry; with ``drones`` empty, the default one (127.0.0.1:14561 + i,
        system id 1 + i, its Crazyflie URI udp://127.0.0.1:19850 + i)."""
        return self.drones[i] if self.drones else DroneLink(f"127.0.0.1:{14561 + i}", 1 + i)

    def crazyflie_profile(self, i, quad_name):
        """Drone i's CrazyflieProfile: its entry's ``profile``, else ``quad_name`` (the
        scenario's system.quad); LinkConfigError naming the field if neither is one."""
        from ..model.crazyflie import BUILT_IN, CrazyflieProfileError, load_crazyflie_profile
        where, name = f"hardware.drones[{i}].profile", self.drone(i).profile
        if not name:
            where, name = "system.quad", quad_name
        if not name or name == "plutox":
            raise LinkConfigError(f"hardware.drones[{i}].profile: a Crazyflie drone needs a "
                                  f"Crazyflie profile here or in system.quad ({', '.join(BUILT_IN)} "
                                  f"or a YAML file), got system.quad {quad_name!r}")
        try:
            return load_crazyflie_profile(name)
        except CrazyflieProfileError as e:
            raise LinkConfigError(f"{where}: {e}") from None

    def drone_links(self, n):
        """The n (address, system id) pairs, defaults filled in; errors name the field."""
        if self.drones and len(self.drones) != n:
            raise LinkConfigError(f"hardware.drones: {len(self.drones)} entries for {n} quads")
        out = []
        for i in range(n):
            d = self.drone(i)
            addr = parse_address(d.address, f"hardware.drones[{i}].address")
            if not 1 <= d.system_id <= 254:
                raise LinkConfigError(f"hardware.drones[{i}].system_id: must be in 1..254, "
                                      f"got {d.system_id}")
            out.append((addr, d.system_id))
        ids = [s for _, s in out] + [self.mocap_system_id]
        if len(set(ids)) != len(ids):
            raise LinkConfigError(f"hardware.drones: system ids must be unique (and differ from "
                                  f"mocap_system_id {self.mocap_system_id}), got {ids}")
        return out

    def validate(self, n):
        """Raise LinkConfigError naming the first bad field."""
        self.drone_links(n)
        parse_address(self.ground_address, "hardware.ground_address")
        parse_address(self.mocap_address, "hardware.mocap_address")
        for name in ("pose_timeout_s", "link_timeout_s", "descent_speed_mps", "descent_gain",
                     "max_descent_s", "connect_timeout_s", "arm_confirm_window_s",
                     "heartbeat_hz", "max_tilt_deg"):
            if not getattr(self, name) > 0:
                raise LinkConfigError(f"hardware.{name}: must be positive, got "
                                      f"{getattr(self, name)}")
        if not 0 < self.max_thrust_fraction <= 1:
            raise LinkConfigError("hardware.max_thrust_fraction: must be in (0, 1], got "
                                  f"{self.max_thrust_fraction}")
        if not 0 <= self.formation_frequency_hz <= 5:
            raise LinkConfigError("hardware.formation_frequency_hz: must be in [0, 5] Hz, got "
                                  f"{self.formation_frequency_hz}")
        if not 0 <= self.blind_thrust_drop < 0.5:
            raise LinkConfigError("hardware.blind_thrust_drop: must be in [0, 0.5), got "
                                  f"{self.blind_thrust_drop}")
        if not 0 <= self.replay_window_s <= 60:
            raise LinkConfigError(f"hardware.replay_window_s: must be in [0, 60] s, got "
                                  f"{self.replay_window_s}")
        if self.arming not in ("prompt", "auto"):
            raise LinkConfigError(f"hardware.arming: expected 'prompt' or 'auto', got "
                                  f"{self.arming!r}")
        if not 1 <= self.mocap_system_id <= 254:
            raise LinkConfigError("hardware.mocap_system_id: must be in 1..254")
        if not (isinstance(self.realtime_priority, int) and 0 <= self.realtime_priority <= 99):
            raise LinkConfigError("hardware.realtime_priority: expected an integer in 0..99 "
                                  f"(0: ordinary scheduling), got {self.realtime_priority!r}")


@dataclass
class HwsimSettings:
    """``qpdrake hwsim``: the realtime plant behind the wire, with the faults to inject."""

    # Rate of its I/O and physics steps, Hz (sets the resolution of injected latency).
    io_rate_hz: float = 500.0
    # New commands take effect within 1 / physics_rate_hz, s (the plant is integrated only
    # when commands change or a frame is taken: that is what costs CPU).
    physics_rate_hz: float = 200.0
    # Mocap frame rate, Hz, and the drones' ATTITUDE telemetry rate, Hz.
    mocap_rate_hz: float = 100.0
    telemetry_rate_hz: float = 50.0
    # Injected on every datagram both ways: drop probability, fixed latency (s) and
    # uniform extra latency in [0, jitter_s] (datagrams may arrive out of order).
    loss: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0
    # Seed of the fault generator.
    seed: int = 0
    # Firmware: no setpoint for this long -> failsafe (level, fixed thrust), s (Pluto: 0.5 s).
    setpoint_timeout_s: float = 0.5
    # Failsafe thrust as a fraction of max thrust; disarm after failsafe_disarm_s in failsafe.
    failsafe_thrust_fraction: float = 0.6
    failsafe_disarm_s: float = 20.0
    # Live Meshcat view of the simulated flight.
    meshcat: bool = False
    # What the simulated drones speak: "mavlink" (hwsim is the drones on the MAVLink wire)
    # or "pluto" (hwsim is a PlutoX per drone, MSP over TCP at hardware.drones[i].
    # pluto_address, and ``qpdrake pluto-bridge`` stands between it and the ground), or
    # "crazyflie" (hwsim is a Crazyflie per drone, CRTP over UDP at the drone's udp://
    # crazyflie_uri, and ``qpdrake crazyflie-bridge`` stands between).
    firmware: str = "mavlink"
    # Where poses go: "mavlink" (ATT_POS_MOCAP to the ground) or "feed" (each frame as the
    # `motioncapture` mock backend's body text, one UDP datagram to mocap_feed_address, for
    # ``qpdrake mocap-bridge`` with backend mock; bridges/mocap_bridge.py says why).
    mocap_output: str = "mavlink"
    mocap_feed_address: str = "127.0.0.1:14580"
    # Pluto and Crazyflie mode: battery voltage at release, V, and its drop per second of
    # flight, V/s (a PlutoX's MSP_ANALOG, a Crazyflie's pm.vbat).
    pluto_battery_v: float = 4.1
    pluto_battery_drain_v_per_s: float = 0.002

    def validate(self):
        for name in ("io_rate_hz", "physics_rate_hz", "mocap_rate_hz", "telemetry_rate_hz",
                     "setpoint_timeout_s",
                     "failsafe_disarm_s"):
            if not getattr(self, name) > 0:
                raise LinkConfigError(f"hwsim.{name}: must be positive, got {getattr(self, name)}")
        if not 0 <= self.loss < 1:
            raise LinkConfigError(f"hwsim.loss: must be in [0, 1), got {self.loss}")
        for name in ("latency_s", "jitter_s"):
            if not 0 <= getattr(self, name) < 5:
                raise LinkConfigError(f"hwsim.{name}: must be in [0, 5) s, got "
                                      f"{getattr(self, name)}")
        if not 0 <= self.failsafe_thrust_fraction <= 1:
            raise LinkConfigError("hwsim.failsafe_thrust_fraction: must be in [0, 1]")
        if self.firmware not in ("mavlink", "pluto", "crazyflie"):
            raise LinkConfigError(f"hwsim.firmware: expected 'mavlink', 'pluto' or 'crazyflie', "
                                  f"got {self.firmware!r}")
        if self.mocap_output not in ("mavlink", "feed"):
            raise LinkConfigError(f"hwsim.mocap_output: expected 'mavlink' or 'feed', got "
                                  f"{self.mocap_output!r}")
        parse_address(self.mocap_feed_address, "hwsim.mocap_feed_address")
        if not 0 < self.pluto_battery_v < 5 or not 0 <= self.pluto_battery_drain_v_per_s < 1:
            raise LinkConfigError("hwsim.pluto_battery_v must be in (0, 5) V and "
                                  "hwsim.pluto_battery_drain_v_per_s in [0, 1) V/s")
