"""``qpdrake crazyflie-bridge``: each Crazyflie's signed MAVLink (the ground's wire, mavwire.py)
<-> cflib (CRTP over a Crazyradio, or UDP to hwsim), the PlutoX bridge's sibling.

To the ground a bridge is the drone, as ``pluto_bridge.py`` is: at ``hardware.drones[i].
address`` it takes setpoints, arm/disarm and the drone's own mocap pose (``hardware.
forward_poses``), and answers HEARTBEAT, ATTITUDE, SYS_STATUS and STATUSTEXT. To the
Crazyflie it is a stock cflib client (``crazyflie_link.py``): rpyt setpoints in absolute
yaw (``flightmode.stabModeYaw`` = 1, set and read back at each connect), degrees and the
profile's thrust units (``model/crazyflie.py``), the pose as extpose, supervisor arming.

Safety, on the bridge's side (every number from the drone profile):

- the firmware levels out 0.5 s after its last setpoint and stops the motors at 2 s, so
  the bridge acts first: no setpoint from the ground for ``ground_link_timeout_s``, the
  battery under ``vbat_land_v``, or the radio link lost: it descends the drone itself,
  latched until the ground disarms: level, yaw held, at ``descent_speed_mps`` on the
  drone's own vz, and stops the motors at touchdown (``crazyflie_descent.py``);
- arming: the supervisor's request, one zero-thrust setpoint (the firmware's thrust lock),
  then the ground's setpoints; the ground's forced disarm (its e-stop) is the supervisor's
  emergency stop, latched until the Crazyflie is rebooted: no arming after it;
- SIGINT/SIGTERM (and the end of ``--duration``): armed drones descend until the ground
  disarms them or the descent ends; a second signal stops at once; any exit disarms.
"""

import json
import math
import os
import signal
import sys
import time
from concurrent.futures import ThreadPoolExecutor

from pydrake.math import RotationMatrix

from ..link import messages as msgs
from ..link.mavwire import MavEndpoint, load_key, mavlink, parse_address
from ..sim.realtime import DeadlineAccount, RealtimePriority
from .crazyflie_descent import Descent
from .crazyflie_link import (BIT_IS_ARMED, BIT_IS_CRASHED, BIT_IS_LOCKED, CONNECT_TIMEOUT_S,
                             FIRMWARE_CUT_S, CrazyflieError, CrazyflieLink,
                             attitude_from_telemetry, check_uri, info_bit, real_crazyflie,
                             setpoint_args)

# The scenario's max thrust may differ from the profile's by this fraction at most.
MAX_THRUST_TOLERANCE = 0.01
# Rates of what goes to the ground, Hz (ATTITUDE also only when a new log block came).
ATTITUDE_HZ, HEARTBEAT_HZ, BATTERY_HZ = 50.0, 5.0, 2.0
# Seconds between the status lines on stderr.
READOUT_S = 5.0
# Where cflib keeps its TOC cache by default (a cached TOC makes a connect ~1 s faster).
DEFAULT_CACHE_DIR = os.path.join("~", ".cache", "qpdrake", "cflib")
ESTOP_TEXT = "emergency stop: latched until the Crazyflie is rebooted"


def statustext_chunks(text, width=50):
    """``text`` as ASCII pieces of at most ``width`` bytes, split at spaces where it can."""
    data, out = text.encode("ascii", "replace"), []
    while len(data) > width:
        cut = data.rfind(b" ", 0, width + 1)
        cut = cut if cut > 0 else width
        out.append(data[:cut])
        data = data[cut:].lstrip(b" ")
    return out + [data]


def check_max_thrust(profile, max_thrust_n, where):
    """Refuse a scenario whose quad's max thrust is not the profile's (within 1 %): the
    ground's thrust fractions would mean other Newtons on the drone."""
    m = profile.max_thrust_n
    if not abs(max_thrust_n - m) <= MAX_THRUST_TOLERANCE * m:
        raise ValueError(f"{where}: max_thrust {max_thrust_n:.4g} N differs from the Crazyflie "
                         f"profile {profile.name!r}'s max_thrust_n {m:.4g} N by more than "
                         f"{100 * MAX_THRUST_TOLERANCE:g} %")


class CrazyflieBridge:
    """One drone: its MAVLink endpoint and its Crazyflie (module docstring).

    ``crazyflie``: the cflib Crazyflie, or a test double with its methods; ``clock``: the
    bridge clock (s) every timing rule runs on; ``threaded=False`` sends inline (tests)."""

    def __init__(self, index, profile, max_thrust_n, mav_address, system_id, ground_address,
                 key, uri, crazyflie, signing=True, allow_network=False, replay_window_s=0.2,
                 clock=time.monotonic, threaded=True, cache_dir=None,
                 connect_timeout_s=CONNECT_TIMEOUT_S):
        where = f"hardware.drones[{index}]"
        check_max_thrust(profile, max_thrust_n, f"quads[{index}] (system.quad)")
        check_uri(uri, allow_network, f"{where}.crazyflie_uri")
        self.i, self.profile, self.max_thrust_n = index, profile, max_thrust_n
        self.system_id, self.ground, self.clock = system_id, ground_address, clock
        self.endpoint = MavEndpoint(mav_address, {ground_address: {255}}, system_id=system_id,
                                    component_id=1, key=key, signing=signing, link_id=system_id,
                                    allow_network=allow_network, replay_window_s=replay_window_s,
                                    where=f"{where}.address")
        self.link = CrazyflieLink(crazyflie, uri, f"drone {index}", clock=clock, cache_dir=cache_dir,
                                  threaded=threaded, connect_timeout_s=connect_timeout_s)
        # The ground wants it armed, since (bridge s); the emergency stop sent (latched).
        self.armed, self.armed_at, self.estop = False, None, False
        # The newest accepted setpoint, when (bridge s), its datagram's arrival (monotonic s).
        self.setpoint, self.setpoint_at, self.setpoint_arrival = None, -math.inf, None
        self.had_setpoint, self._stamp = False, None    # one since arming; its time_boot_ms
        self.last_thrust_n, self.last_yaw = 0.0, 0.0   # the ground's last command (N, rad)
        # Why the bridge descends (or None), its law (Descent); every descent: start, why, end.
        self.descent, self.descent_law, self.descents = None, None, []
        self.poses_received = self.poses_invalid = 0
        self.vbat, self.events = None, []         # the newest battery voltage read, V; log
        self._pose_t = self._refused = self._telemetry_used = None
        self._pose_at = -math.inf                 # a mocap pose last forwarded (bridge s)
        self._drops_seen, self._up, self._warned_battery = 0, False, False
        self._due = dict.fromkeys(("attitude", "heartbeat", "battery"), -math.inf)
        self._text_id = 0                         # STATUSTEXT id of the last chunked text

    def _tell_ground(self, text):
        """Log ``text`` and send it to the ground as STATUSTEXT: 50 characters a message, so a
        longer text goes in chunks split between words (MAVLink 2's id and chunk_seq)."""
        self.events.append((time.time(), round(self.clock(), 4), text))
        print(f"crazyflie-bridge: drone {self.i}: {text}", file=sys.stderr, flush=True)
        chunks = statustext_chunks(text)
        self._text_id = self._text_id % 0xFFFF + 1
        for seq, chunk in enumerate(chunks):
            self.endpoint.send(mavlink.MAVLink_statustext_message(
                mavlink.MAV_SEVERITY_WARNING, chunk, self._text_id if len(chunks) > 1 else 0,
                seq), self.ground)

    def start_descent(self, why, now=None):
        """The bridge's own descent (latched until the ground disarms); only when armed."""
        if self.descent is not None or not self.armed or self.estop:
            return
        now = self.clock() if now is None else now
        self.descent = why
        self.descent_law = Descent(self.profile, self.last_thrust_n, now, self._tell_ground)
        self.descents.append(dict(t=round(now, 4), why=why))
        self._tell_ground(f"descending: {why}")

    def _disarm(self, why):
        """Stop the motors (zero thrust, then the supervisor's disarm) and say why."""
        if self.descent is not None:            # how the descent ended, for the summary
            self.descents[-1].update(end_t=round(self.clock(), 4), end=why)
        self.armed, self.descent = False, None
        self.link.request("disarm")
        self._tell_ground(why)

    def _refuse(self, why):
        """Tell the ground why its ARM was refused, once per reason."""
        if why != self._refused:
            self._refused = why
            self._tell_ground(f"arming refused: {why}")

    # --- the ground -------------------------------------------------------------------

    def handle_ground(self, now):
        """Setpoints, commands and poses from the ground (never blocks)."""
        for r in self.endpoint.poll():
            sp = msgs.decode_setpoint(r.msg, self.system_id)
            if sp is not None:
                stamp = r.msg.time_boot_ms
                if self._stamp is not None and (stamp - self._stamp) % 2**32 > 2**31:
                    continue           # older than the setpoint in force
                self._stamp, self.setpoint, self.setpoint_at = stamp, sp, now
                self.setpoint_arrival = r.arrival
                self.had_setpoint = self.had_setpoint or self.armed
                if self.descent is None:
                    self.last_yaw, self.last_thrust_n = sp[2], sp[3] * self.max_thrust_n
                continue
            cmd = msgs.decode_command(r.msg, self.system_id)
            if cmd is not None:
                self._command(r.msg.command, *cmd, now)
            elif r.msg.get_type() == "ATT_POS_MOCAP":
                self._pose(r.msg, now)
            elif r.msg.get_type() not in ("HEARTBEAT", "COMMAND_LONG", "SET_ATTITUDE_TARGET"):
                self.endpoint.reject_invalid()

    def _command(self, command, what, forced, now):
        """Act on the ground's arm / disarm (forced: the e-stop) and acknowledge it."""
        ok = True
        if what == "arm" and not self.armed:
            if self.estop:
                ok = False
                self._refuse(ESTOP_TEXT)
            elif not self.link.connected:
                ok = False
                self._refuse("no link to the Crazyflie")
            else:
                self.armed, self.armed_at, self.descent = True, now, None
                self.setpoint, self._stamp, self.had_setpoint = None, None, False
                self.last_thrust_n, self._refused = 0.0, None
                self.link.request("arm")
                self._tell_ground("armed by the ground")
        elif what == "arm" and not self.reported_armed() and self.link.connected:
            self.link.request("arm")   # the ground repeats ARM until the drone says armed
        elif what == "disarm" and forced:
            if not self.estop:
                self.estop, self.armed, self.descent = True, False, None
                self.link.request("estop")
                self._tell_ground(ESTOP_TEXT)
        elif what == "disarm" and self.armed:
            self._disarm("disarmed by the ground")
        elif what == "disarm" and self.reported_armed():
            self.link.request("disarm")    # the ground repeats it until the drone agrees
        self.endpoint.send(msgs.command_ack(command, ok), self.ground)

    def _pose(self, msg, now):
        """The drone's own mocap pose -> extpose (z-up world), once per newer frame."""
        pose = msgs.decode_pose(msg)
        self.poses_received += 1
        if pose is None:
            self.poses_invalid += 1
            return
        t, p, R = pose
        if self._pose_t is not None and t <= self._pose_t:
            return                     # a frame we passed on already, or an older one
        try:
            q = RotationMatrix(R).ToQuaternion()
        except (RuntimeError, ValueError):
            self.poses_invalid += 1
            return
        self._pose_t, self._pose_at = t, now
        self.link.post_pose((float(p[0]), float(p[1]), float(p[2]),
                             q.x(), q.y(), q.z(), q.w()))

    # --- the drone --------------------------------------------------------------------

    def reported_armed(self):
        """Armed as the ground should see it: the supervisor.info bit, or before the first
        log block the supervisor's answer to the arming request."""
        tel = self.link.telemetry
        if tel is not None:
            return info_bit(tel[0].info, BIT_IS_ARMED)
        return self.armed and bool(self.link.arm_ack)

    def failsafe(self):
        """What the heartbeat calls failsafe: descending on its own, no link, e-stopped, or
        the supervisor locked (crashed, or tumbled to the point of a reboot)."""
        tel = self.link.telemetry
        locked = tel is not None and (info_bit(tel[0].info, BIT_IS_LOCKED) or
                                      info_bit(tel[0].info, BIT_IS_CRASHED))
        return self.descent is not None or not self.link.connected or self.estop or locked

    def _watch_link(self, now):
        """The link's news to the ground; a drop descends, a long one (motors cut) disarms."""
        while self.link.news:
            self._tell_ground(self.link.news.popleft())
        if self.link.drops != self._drops_seen:
            self._drops_seen = self.link.drops
            self.start_descent("link to the Crazyflie lost", now)
        if self.link.connected and not self._up and self.armed and \
                (self.link.last_outage_s or 0.0) > FIRMWARE_CUT_S:
            self._disarm(f"link back after {self.link.last_outage_s:.1f} s: the firmware had "
                         f"stopped the motors at {FIRMWARE_CUT_S:g} s; disarmed")
        self._up = self.link.connected

    def _watch_battery(self, now):
        """Low battery: one warning; under vbat_land_v the bridge's descent."""
        tel = self.link.telemetry
        if tel is None:
            return
        vbat, p = tel[0].vbat_v, self.profile
        self.vbat = vbat
        if self.armed and vbat < p.vbat_land_v:
            self.start_descent(f"battery {vbat:.2f} V below {p.vbat_land_v:g} V", now)
        elif vbat < p.vbat_warn_v and not self._warned_battery:
            self._warned_battery = True
            self._tell_ground(f"battery low: {vbat:.2f} V")

    def setpoint_to_send(self, now):
        """(setpoint_args, ground arrival or None) to post now, or None (send nothing)."""
        p = self.profile
        if not self.armed or self.estop:
            return None
        if self.descent is None:
            since = self.setpoint_at if self.had_setpoint else self.armed_at
            if now - since >= p.ground_link_timeout_s - 1e-9:
                if not self.had_setpoint:
                    self._disarm(f"no setpoint within {p.ground_link_timeout_s:g} s of "
                                 "arming: disarmed")
                    return None
                self.start_descent(f"no setpoint from the ground for {now - since:.2f} s", now)
        if self.descent is not None:
            units, end = self.descent_law.step(now, self.link.telemetry, self._pose_at)
            if end:
                self._disarm(end)
                return None
            return setpoint_args(0.0, 0.0, self.last_yaw, units), None
        if not self.had_setpoint:
            return None
        roll, pitch, yaw, fraction = self.setpoint
        units = p.thrust_units(fraction * self.max_thrust_n)
        return setpoint_args(roll, pitch, yaw, units), self.setpoint_arrival

    def _due_now(self, what, now, rate_hz):
        """True once per period of ``rate_hz`` (Hz) on the bridge clock for ``what``."""
        if now + 1e-9 < self._due[what]:
            return False
        self._due[what] = max(self._due[what] + 1.0 / rate_hz, now)
        return True

    def tick(self, now):
        """One main-loop cycle: ground in, link news, failsafes, setpoint posted, telemetry
        out. Touches cflib only through the link's slots: it never blocks."""
        self._watch_link(now)
        self.handle_ground(now)
        self._watch_battery(now)
        out = self.setpoint_to_send(now)
        if out is not None:
            self.link.post_setpoint(*out)
        self.link.pump()
        tel = self.link.telemetry
        if tel is not None and tel is not self._telemetry_used and \
                self._due_now("attitude", now, ATTITUDE_HZ):
            self._telemetry_used = tel
            self.endpoint.send(msgs.attitude(now * 1e3, *attitude_from_telemetry(tel[0])),
                               self.ground)
        if self._due_now("heartbeat", now, HEARTBEAT_HZ):
            self.endpoint.send(msgs.drone_heartbeat(self.reported_armed(), self.failsafe()),
                               self.ground)
        if tel is not None and self._due_now("battery", now, BATTERY_HZ):
            self.endpoint.send(mavlink.MAVLink_sys_status_message(
                0, 0, 0, 0, int(round(tel[0].vbat_v * 1000)), -1, -1, 0, 0, 0, 0, 0, 0),
                self.ground)

    def readout(self):
        """One status line for stderr."""
        parts = [f"drone {self.i} ({self.link.uri})",
                 "connected" if self.link.connected else "NO LINK",
                 "armed" if self.reported_armed() else "disarmed",
                 "battery ?" if self.vbat is None else f"{self.vbat:.2f} V",
                 f"{self.link.sent} setpoints, {self.link.extposes} extposes"]
        if self.descent:
            parts.append(f"DESCENDING ({self.descent})")
        if self.estop:
            parts.append("EMERGENCY STOP LATCHED: reboot the Crazyflie")
        return ", ".join(parts)

    def summary(self):
        """This drone's part of crazyflie_bridge.json."""
        return dict(drone=self.i, system_id=self.system_id, **self.link.summary(),
                    poses_received=self.poses_received, poses_invalid=self.poses_invalid,
                    emergency_stop_latched=self.estop, descents=self.descents,
                    armed=self.armed, battery_v=self.vbat,
                    rejected=self.endpoint.counters.rejected, events=self.events)

    def close(self):
        """Disarm if armed, join the sender, close cflib's link and the socket."""
        if self.armed:
            self._disarm("disarmed: the bridge is stopping")
        self.link.close()
        self.endpoint.close()


def make_bridges(scenario, drones=None, cache_dir=DEFAULT_CACHE_DIR, crazyflie_factory=None,
                 clock=time.monotonic, threaded=True, connect_timeout_s=CONNECT_TIMEOUT_S):
    """A connected CrazyflieBridge for each drone index in ``drones`` (all if None).

    ``crazyflie_factory(i, uri, cache_dir)``: the Crazyflie object of drone i (default: a
    stock cflib one with its TOC cache in ``cache_dir``, created if missing). Every drone
    connects at once; CrazyflieError names the first that did not (all are closed then)."""
    hw = scenario.hardware
    system = scenario.system.build()
    n = system.n
    hw.validate(n)
    if not hw.forward_poses:
        raise ValueError("hardware.forward_poses: must be true for Crazyflie drones (their "
                         "estimator flies on the mocap pose the bridge passes on as extpose)")
    links = hw.drone_links(n)
    ground = parse_address(hw.ground_address, "hardware.ground_address")
    key = load_key(hw.key_file, "hardware.key_file") if hw.signing else None
    cache_dir = os.path.expanduser(cache_dir)
    factory = crazyflie_factory or (lambda i, uri, cache: real_crazyflie(cache))
    chosen = list(range(n) if drones is None else drones)
    uris = {}
    bridges = []
    try:
        for i in chosen:
            if not 0 <= i < n:
                raise ValueError(f"--drone {i}: the scenario has quads 0..{n - 1}")
            uri = hw.drone(i).uri(i)
            if uri in uris.values():
                raise ValueError(f"hardware.drones[{i}].crazyflie_uri: {uri} is drone "
                                 f"{[j for j, u in uris.items() if u == uri][0]}'s too")
            uris[i] = uri
            profile = hw.crazyflie_profile(i, scenario.system.quad)
            (addr, sid) = links[i]
            bridges.append(CrazyflieBridge(
                i, profile, system.quads[i].max_thrust, addr, sid, ground, key, uri,
                factory(i, uri, cache_dir), signing=hw.signing, allow_network=hw.allow_network,
                replay_window_s=hw.replay_window_s, clock=clock, threaded=threaded,
                cache_dir=cache_dir, connect_timeout_s=connect_timeout_s))
        # Every drone connects at once (each waits up to its timeout); the first error wins.
        with ThreadPoolExecutor(max(1, len(bridges))) as pool:
            for done in [pool.submit(b.link.connect) for b in bridges]:
                done.result()
    except Exception:
        for b in bridges:
            b.close()
        raise
    return bridges


def serve(scenario, drones=None, duration_s=None, output_dir=None, cache_dir=DEFAULT_CACHE_DIR):
    """``qpdrake crazyflie-bridge``: connect, bridge until stopped, close; the exit status
    (2: the scenario or a Crazyflie refused; the error, on stderr, names the field or drone)."""
    try:
        bridges = make_bridges(scenario, drones, cache_dir)
    except (ValueError, OSError, CrazyflieError) as e:
        print(f"qpdrake crazyflie-bridge: {e}", file=sys.stderr)
        return 2
    try:
        run(bridges, duration_s or math.inf, output_dir,
            priority=scenario.hardware.realtime_priority)
    finally:       # all at once: each close waits for its sender, maybe mid-reconnect
        with ThreadPoolExecutor(max(1, len(bridges))) as pool:
            list(pool.map(lambda b: b.close(), bridges))
        print("\n".join(f"crazyflie-bridge: {b.readout()}" for b in bridges), file=sys.stderr)
    return 0


def run(bridges, duration_s=math.inf, output_dir=None, clock=time.monotonic, priority=0):
    """Tick every bridge on absolute deadlines at the fastest profile's send rate until the
    duration or a stop signal, under SCHED_FIFO ``priority`` where the OS grants it
    (sim/realtime.py; 0: ordinary). Returns the summaries (also written to
    ``output_dir/crazyflie_bridge.json``)."""
    with RealtimePriority(priority, "qpdrake crazyflie-bridge") as rt:
        summaries = _run(bridges, duration_s, clock)
    summaries["realtime_scheduling"] = rt.granted
    if output_dir:
        os.makedirs(output_dir, exist_ok=True)
        with open(os.path.join(output_dir, "crazyflie_bridge.json"), "w") as f:
            json.dump(summaries, f, indent=2)
    return summaries


def _run(bridges, duration_s, clock):
    """run's loop, the stop signals' handlers installed meanwhile: the summaries."""
    rate = max(b.profile.send_rate_hz for b in bridges)
    dt = 1.0 / rate
    # A stop waits for the ground's disarm, or for the bridge's own descent to end.
    stop_wait = max(b.profile.land_disarm_s for b in bridges) + 1.0
    stops = []

    def on_signal(signum, _frame):
        """The first stop descends the armed drones; a second ends the loop."""
        stops.append(clock())
        if len(stops) == 1:
            for b in bridges:
                b.start_descent(f"bridge stopped by {signal.Signals(signum).name}")

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    start, k = clock(), 0
    readout_at = start + READOUT_S
    deadlines = DeadlineAccount(dt)
    try:
        print("crazyflie-bridge: ready; " + "; ".join(
            f"drone {b.i}: MAVLink at {b.endpoint.address[0]}:{b.endpoint.address[1]}, "
            f"Crazyflie at {b.link.uri}" for b in bridges), flush=True)
        while True:
            k += 1
            deadline = start + k * dt
            now = clock()
            if deadline > now:
                time.sleep(deadline - now)
            now = clock()
            deadlines.tick(now - deadline)
            for b in bridges:
                b.tick(now)
            if now >= readout_at:
                readout_at = now + READOUT_S
                for b in bridges:
                    print(f"crazyflie-bridge: {b.readout()}", file=sys.stderr, flush=True)
            if len(stops) > 1:
                break
            if now - start > duration_s and not stops:
                stops.append(now)              # the duration is over: land first, as a stop
                for b in bridges:
                    b.start_descent("the bridge's --duration is over", now)
            if stops and (not any(b.armed for b in bridges) or now - stops[0] > stop_wait):
                break
    finally:
        for b in bridges:           # whatever ended the loop: motors stopped before closing
            if b.armed:
                b._disarm("disarmed: the bridge is stopping")
        for s, h in old.items():
            signal.signal(s, h)
    # ticks, deadline_misses, overruns, max/p99 lateness, worst_ticks (DeadlineAccount)
    return dict(rate_hz=rate, **deadlines.summary(), drones=[b.summary() for b in bridges])
