"""``qpdrake hwsim``: the plant and each drone's firmware in realtime, behind the real wire.

It answers exactly as the drones and the mocap would (same addresses, same signed
MAVLink), so the ground station cannot tell it from hardware:

- one socket per drone at ``hardware.drones[i].address``: takes setpoints and
  arm/disarm commands, sends HEARTBEAT (2 Hz) and ATTITUDE telemetry; in Pluto and
  Crazyflie mode (``hwsim.firmware``) a bridge owns that address, and hwsim is each
  drone's PlutoX (MSP/TCP) or Crazyflie (CRTP/UDP) behind it instead;
- one mocap socket at ``hardware.mocap_address``: ATT_POS_MOCAP of every body at
  ``hwsim.mocap_rate_hz``;
- firmware per drone: arming state, tilt and thrust limits, setpoint timeout ->
  failsafe (level, fixed thrust), disarm after ``failsafe_disarm_s``; disarmed
  motors give neither thrust nor moment;
- faults on every datagram both ways: loss, latency, jitter (``hwsim`` fields),
  scheduled link cuts, and optional attack traffic for security tests.

Physics (physics.py) has slack cables and the floor. It starts on the floor when the
scenario takes off (``phases.enabled``), else it is held at the scenario's hover start
until every drone is armed and has a setpoint (a hand launch); then it runs in realtime.
The flight ends when every drone that flew is disarmed again; every touchdown on the floor
(each body, its sink speed) is in the summary. The loop paces itself to absolute
deadlines at ``io_rate_hz`` and counts the ones it misses.

This module is the wire and the loop; the pieces it drives live beside it:
``physics`` (plant, PIDs, touchdown and crash), ``firmware`` (each drone's
flight controller), ``faults`` (loss, latency, jitter, cuts, attacks) and
``view`` (Meshcat).
"""

import dataclasses
import json
import math
import os
import signal
import socket
import sys
import time
from functools import partial

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RollPitchYaw, RotationMatrix

from ..common import jit
from ..model import dynamics
from ..sim.mocap import MocapFrames
from ..sim.monitors import report_compilations
from ..sim.realtime import DeadlineAccount, RealtimePriority
from ..link import messages as msgs
from .faults import Attacker, FaultyPipe, LinkCut, LinkCuts, parse_cut
from .firmware import make_firmware
from .physics import HwsimPhysics
from .view import HwsimView
from ..link.mavwire import LinkConfigError, MavEndpoint, load_key, parse_address

# LinkCut and parse_cut are re-exported: `--cut_link` callers build cuts from here.
__all__ = ["Hwsim", "LinkCut", "feed_text", "parse_cut", "serve"]


class Hwsim:
    """The realtime hardware simulator for one scenario (module docstring)."""

    def __init__(self, scenario, cuts=(), attacks_hz=0.0, clock=time.monotonic):
        self.scenario = scenario
        hw, self.s = scenario.hardware, scenario.hwsim
        self.params = params = scenario.system.build()
        self.n = n = params.n
        hw.validate(n)
        self.s.validate()
        self.clock = clock
        self.links = hw.drone_links(n)
        self.ground = parse_address(hw.ground_address, "hardware.ground_address")
        self.mocap_address = parse_address(hw.mocap_address, "hardware.mocap_address")
        self.key = load_key(hw.key_file, "hardware.key_file") if hw.signing else None
        ground_peer = {self.ground: {255}}
        self.pluto = self.s.firmware == "pluto"
        self.crazyflie = self.s.firmware == "crazyflie"
        self.feed = self.s.mocap_output == "feed"
        if attacks_hz and self.feed:
            raise LinkConfigError("--attacks_hz: needs hwsim.mocap_output: mavlink (the "
                                  "attacks imitate the mocap on the MAVLink wire)")
        self.cuts = LinkCuts(cuts, n, self.s.firmware)
        # Pluto and Crazyflie mode: the bridges own the drones' MAVLink addresses; hwsim is
        # the PlutoX or the Crazyflie behind each.
        self.drone_eps = [] if self.pluto or self.crazyflie else [
            MavEndpoint(addr, ground_peer, system_id=sid, component_id=1,
                        key=self.key, signing=hw.signing, link_id=sid,
                        allow_network=hw.allow_network, where=f"hardware.drones[{i}].address",
                        replay_window_s=hw.replay_window_s)
            for i, (addr, sid) in enumerate(self.links)]
        # Feed mode: the mocap bridge owns the mocap's address; hwsim feeds the bridge.
        self.mocap_ep = None if self.feed else MavEndpoint(
            self.mocap_address, {}, system_id=hw.mocap_system_id, key=self.key,
            signing=hw.signing, link_id=hw.mocap_system_id, allow_network=hw.allow_network,
            where="hardware.mocap_address")
        self.feed_address = parse_address(self.s.mocap_feed_address, "hwsim.mocap_feed_address")
        self.feed_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM) if self.feed else None
        # Sockets before physics, so a taken address fails fast; a PlutoX's sensors look the
        # physics up only when they read it.
        self.firmware = []
        try:
            self.firmware = make_firmware(hw, self.s, params, lambda i: self.physics.sense(i),
                                          quad_name=scenario.system.quad)
        except Exception:
            self.close()            # free the addresses taken so far: a retry may need them
            raise
        rng = np.random.default_rng(self.s.seed)
        self.inbound, self.outbound = FaultyPipe(self.s, rng), FaultyPipe(self.s, rng)
        self._crtp_flown = set()       # Crazyflies armed once: loss applies to them
        if self.crazyflie:      # a Crazyflie's answers go through the faults, as MAVLink does
            for i, fw in enumerate(self.firmware):
                fw.transmit = partial(self._queue_crtp, i)
        self.attacks_hz = attacks_hz
        self.attacker = Attacker(hw, self.key, self.mocap_ep, self.ground)
        self.physics = HwsimPhysics(scenario, params)
        # The mocap's noise (scenario.mocap), drawn as the simulated vehicles draw it.
        mocap = scenario.mocap
        self._noise = MocapFrames(self.physics.params, mocap) if (
            mocap.position_noise_m > 0 or mocap.orientation_noise_rad > 0) else None
        self.deadlines = DeadlineAccount(1.0 / self.s.io_rate_hz)   # its own loop's ticks
        self.compiled_in_flight = None         # set when run() ends
        self.realtime_scheduling = False       # SCHED_FIFO granted to run()'s loop
        self.log_t, self.log_x = [], []
        # Beside each logged state: the cable modes (1 taut), tensions (N) and the commands
        # the firmwares gave the PIDs (roll, pitch, yaw rad, thrust N per drone), for
        # flight.mcap; buffered here and written at the end, never in the loop.
        self.log_taut, self.log_tension, self.log_commands = [], [], []
        self.start_unix_s = None      # the unix time of flight time 0 (the release)
        self._stop = False
        self._view = None

    # The physics' own state, read-only here: the wire and the loop act on flight time.
    plant = property(lambda self: self.physics.plant)
    layout = property(lambda self: self.physics.layout)
    released_at = property(lambda self: self.physics.released_at)
    flight_t = property(lambda self: self.physics.flight_t)
    touchdown = property(lambda self: self.physics.touchdown)
    crash = property(lambda self: self.physics.crash)

    def state(self):
        return self.physics.state()

    # --- wire -----------------------------------------------------------------------

    def _cut(self, source, telemetry):
        """True if a link cut drops this datagram of ``source`` (-1: the mocap); cuts act
        in flight time, so none before the release."""
        return self.released_at is not None and \
            self.cuts.drops(source, telemetry, self.flight_t)

    def _receive(self, now):
        """Take the due commands; True if any reached a firmware (the physics must catch up)."""
        took = False
        if self.pluto:
            if self.released_at is not None:
                for drone in self.cuts.tcp_due(self.flight_t):
                    self.firmware[drone].drop_connection(self.flight_t)
            for fw in self.firmware:
                took |= fw.poll(now, self.flight_t)
            return took
        if self.crazyflie:
            for i, fw in enumerate(self.firmware):
                for data, addr in fw.receive():
                    if not self._cut(i, telemetry=False):
                        self.inbound.push(now, (i, data, addr), lossless=self._crtp_lossless(i))
            for i, data, addr in self.inbound.due(now):
                took |= self.firmware[i].handle(data, addr, now, self.flight_t)
            for fw in self.firmware:
                fw.stream(now, self.flight_t)
            return took
        for i, ep in enumerate(self.drone_eps):
            for data, addr, _ in ep.recv_raw():
                if self._cut(i, telemetry=False):
                    continue
                self.inbound.push(now, (i, data, addr))
        for i, data, addr in self.inbound.due(now):
            took |= self.deliver(i, data, addr, now)
        return took

    def deliver(self, i, data, addr, now):
        """One datagram to drone i's firmware, through its endpoint's checks; True if it
        changed what the firmware does."""
        fw, sid = self.firmware[i], self.links[i][1]
        took = False
        for r in self.drone_eps[i].accept(data, addr, now):
            sp = msgs.decode_setpoint(r.msg, sid)
            if sp is not None:
                took |= fw.take_setpoint(sp, r.msg.time_boot_ms, now) is not False
                continue
            cmd = msgs.decode_command(r.msg, sid)
            if cmd is not None:
                fw.command(cmd, now, self.flight_t)
                self._queue(now, i, msgs.command_ack(r.msg.command, True))
                took = True
            elif r.msg.get_type() != "HEARTBEAT":
                self.drone_eps[i].reject_invalid()
        return took

    def _queue(self, now, source, msg):
        """Pack ``msg`` from drone ``source`` (-1: mocap) and send it through the faults."""
        if self._cut(source, telemetry=True):
            return
        ep = self.mocap_ep if source < 0 else self.drone_eps[source]
        self.outbound.push(now, (source, ep.pack(msg)))

    def _queue_crtp(self, i, data, addr, now):
        """Send Crazyflie i's CRTP datagram to ``addr`` (its bridge) through the faults."""
        if not self._cut(i, telemetry=True):
            self.outbound.push(now, (("crtp", i), (data, addr)), lossless=self._crtp_lossless(i))

    def _crtp_lossless(self, i):
        """Whether Crazyflie i's datagrams escape ``hwsim.loss`` (not latency): until it is
        first armed. A Crazyradio acknowledges and resends every packet, so the TOC and
        parameter exchange of a connect arrives whole on a lossy radio; cflib's UDP driver
        resends nothing and would wait for a lost answer forever. In flight a lost
        setpoint or log packet is what loss means."""
        if self.firmware[i].armed:
            self._crtp_flown.add(i)
        return i not in self._crtp_flown

    def _send_due(self, now):
        for source, data in self.outbound.due(now):
            if source == "feed":
                self.feed_sock.sendto(data, self.feed_address)
                continue
            if isinstance(source, tuple):
                self.firmware[source[1]].send_now(*data)
                continue
            ep = self.mocap_ep if source < 0 else self.drone_eps[source]
            ep.send_bytes(data, self.ground)
            if source < 0:
                self.attacker.remember(now, data)

    def _mocap_frame(self, now, now_unix):
        """Send every body's pose as it is at ``now`` (``now_unix`` on the unix clock)."""
        st = self.state()
        stamp = int(now_unix * 1e6)
        xq = dynamics.quad_positions(self.physics.p, st)
        # What the mocap sends (with its noise); the view draws the truth.
        seen, xq = self._noisy(st) if self._noise is not None else (st, xq)
        if self.feed:
            if not self._cut(-1, telemetry=True):
                # First line: the capture time (unix s), as a mocap SDK gives it with each
                # frame; then the mock backend's body text (mocap_bridge.FeedSource).
                self.outbound.push(now, ("feed", (f"{stamp * 1e-6!r}\n" + feed_text(
                    [("payload", seen.x0, seen.R0)] +
                    [(f"quad{i}", xq[i], seen.R[i]) for i in range(self.n)])).encode()))
            if self._view is not None:
                self._view.draw(st)
            return
        self.mocap_ep.mav.srcComponent = msgs.PAYLOAD_COMPONENT
        self._queue(now, -1, msgs.pose(stamp, seen.x0, seen.R0))
        for i in range(self.n):
            self.mocap_ep.mav.srcComponent = msgs.quad_component(i)
            self._queue(now, -1, msgs.pose(stamp, xq[i], seen.R[i]))
        if self._view is not None:
            self._view.draw(st)

    def _noisy(self, st):
        """(state with the payload's pose, quad positions) as the noisy mocap sees them; the
        quads' attitudes in the state's R too (a copy of ``st``)."""
        geometry = self._noise.geometry(self.physics.params)
        body = self._noise.measure(0.0, self.physics.x, geometry)[1:].reshape(self.n + 1, -1)
        R = [RotationMatrix(Quaternion(q / np.linalg.norm(q))).matrix() for q in body[:, 3:7]]
        st = dataclasses.replace(st, x0=body[0, :3].copy(), R0=R[0], R=np.array(R[1:]))
        return st, body[1:, :3].copy()

    def _telemetry(self, now, heartbeat):
        if self.pluto or self.crazyflie:
            return           # a PlutoX answers MSP requests, a Crazyflie streams its log blocks
        st = self.state()
        for i, fw in enumerate(self.firmware):
            if heartbeat:
                self._queue(now, i, msgs.drone_heartbeat(fw.armed, fw.failsafe_since is not None))
            rpy = RollPitchYaw(RotationMatrix.ProjectToRotationMatrix(st.R[i]))
            self._queue(now, i, msgs.attitude(self.flight_t * 1e3, rpy.roll_angle(),
                                              rpy.pitch_angle(), rpy.yaw_angle()))

    # --- the loop -------------------------------------------------------------------

    def start_meshcat(self):
        self._view = HwsimView(self.physics.params)      # the true mechanism, as flown

    def stop(self, *_):
        self._stop = True

    def run(self, duration_s, ready=None):
        """Serve until ``duration_s`` of flight has passed, the flight ended or stop() is
        called, under realtime scheduling where the OS grants it (sim/realtime.py)."""
        with RealtimePriority(self.scenario.hardware.realtime_priority, "qpdrake hwsim") as rt:
            self.realtime_scheduling = rt.granted
            self._serve(duration_s, ready)

    def _serve(self, duration_s, ready):
        dt = 1.0 / self.s.io_rate_hz
        mocap_every = max(1, round(self.s.io_rate_hz / self.s.mocap_rate_hz))
        tele_every = max(1, round(self.s.io_rate_hz / self.s.telemetry_rate_hz))
        hb_every = max(1, round(self.s.io_rate_hz / 2.0))
        attack_every = round(self.s.io_rate_hz / self.attacks_hz) if self.attacks_hz else 0
        log_every = max(1, round(self.s.io_rate_hz / 100.0))
        compiled_before = jit.compilations()
        if ready:
            ready()
        physics_dt = 1.0 / self.s.physics_rate_hz
        start, k, attacks, ended_at, flown = self.clock(), 0, 0, None, False
        unix_start = time.time()
        self._unix_of = lambda t_clock: unix_start + (t_clock - start)
        last_step, took = -math.inf, False
        while not self._stop:
            k += 1
            deadline = start + k * dt
            now = self.clock()
            if deadline > now:
                time.sleep(deadline - now)
            now = self.clock()
            # The frames taken this tick show the plant at ``deadline`` (physics follows the
            # tick grid, as a mocap's cameras do whatever the host is doing), so they are
            # stamped with it on the unix clock: a late tick delivers its frame late, it
            # does not move it off the 100 Hz grid (which the ground would count as lost).
            late = now - deadline
            # On the unix clock, but counted on the monotonic one from the start: a VM's
            # wall clock can be stepped mid-flight (NTP), which would tear a hole of that
            # size into the capture times (the ground counted one as 90 lost frames).
            now_unix = unix_start + (deadline - start)
            self.deadlines.tick(late)
            took = self._receive(now) or took
            frame_due = k % mocap_every == 0
            # Commands take effect when they arrive (within 1/physics_rate_hz), frames show
            # the state when taken; in between the plant runs on its own and nobody looks.
            if frame_due or (took and now - last_step >= physics_dt):
                self.physics.step(now, True, self.firmware, deadline)
                last_step, took = now, False
            else:
                self.physics.step(now, False, self.firmware, deadline)
            if frame_due:
                if self.released_at is not None:
                    self.physics.judge(self.flight_t)
                self._mocap_frame(now, now_unix)
            if k % tele_every == 0:
                self._telemetry(now, heartbeat=k % hb_every == 0)
            if attack_every and self.released_at is not None and ended_at is None and \
                    k % attack_every == 0:
                self.attacker.attack(now, attacks, self.state())
                attacks += 1
            self._send_due(now)
            if self.released_at is not None and k % log_every == 0:
                self.log_t.append(self.flight_t)
                # The integrator's own state, as the simulated engines log theirs. Packed from
                # a PlantState it was validated again (to 1e-9), and a slack cable at its
                # length, |r_i| past 1 by under 1e-6, stopped hwsim mid-flight.
                self.log_x.append(self.physics.x.copy())
                self.log_taut.append(self.physics.taut.copy())
                self.log_tension.append(self.physics.tension.copy())
                self.log_commands.append(self.physics.commands.copy())
            armed = any(f.armed for f in self.firmware)
            flown = flown or armed
            # The flight ends when every drone that flew is disarmed again (on the floor,
            # by a descent, a stop or its failsafe), at a crash, or at the duration.
            done = self.flight_t >= duration_s or self.crash or (
                self.released_at is not None and flown and not armed)
            if done and ended_at is None:
                ended_at = now
            if ended_at is not None and now - ended_at > 1.0:
                break          # keep answering a second more, so the ground sees the end
        self.compiled_in_flight = report_compilations(compiled_before)
        if self.released_at is not None:
            self.start_unix_s = self._unix_of(self.released_at)

    def summary(self):
        return dict(
            released=self.released_at is not None,
            flight_s=self.flight_t,
            crashed=self.crash is not None,
            crash_reason=self.crash[1] if self.crash else None,
            crash_time_s=self.crash[0] if self.crash else None,
            touchdown=self.touchdown,
            touchdowns=self.physics.touchdowns,
            max_touchdown_speed_mps=max((d["speed_mps"] for d in self.physics.touchdowns),
                                        default=None),
            started_on_floor=self.physics.on_floor,
            firmware=self.s.firmware,
            drones=[dict(system_id=sid, **f.summary())
                    for f, (_, sid) in zip(self.firmware, self.links)],
            io_rate_hz=self.s.io_rate_hz,
            realtime_scheduling=self.realtime_scheduling,
            # ticks, deadline_misses (overruns: its own work took longer than a tick),
            # max_lateness_s, lateness_p99_s, worst_ticks (sim/realtime.py DeadlineAccount)
            **self.deadlines.summary(),
            # Kernel versions compiled while it served (common/jit.py): should be 0.
            kernels_compiled_in_flight=self.compiled_in_flight,
            physics_s=self.physics.physics_s,
            physics_max_s=self.physics.physics_max_s,
            faults=dict(dropped_in=self.inbound.dropped, dropped_out=self.outbound.dropped,
                        cut=self.cuts.dropped, cuts_started_unix_s=self.cuts.started),
            attacks_sent=self.attacker.sent,
            rejected=[ep.counters.rejected for ep in self.drone_eps],
        )

    def write(self, output_dir):
        os.makedirs(output_dir, exist_ok=True)
        with open(os.path.join(output_dir, "hwsim.json"), "w") as f:
            json.dump(self.summary(), f, indent=2)
        np.savez_compressed(os.path.join(output_dir, "hwsim_trajectory.npz"),
                            t=np.array(self.log_t), true_state=np.array(self.log_x),
                            state_names=np.array(self.layout.names()))
        if self.log_t:
            self.write_flight_log(os.path.join(output_dir, "flight.mcap"))

    def write_flight_log(self, path):
        """flight.mcap of hwsim's truth (sim/flight_log.py): the true state, cable modes and
        tensions at its log rate and the commands its firmwares gave, its summary as the
        metadata record ``hwsim`` and the scenario it served attached."""
        from pydrake.common.yaml import yaml_dump_typed
        from ..sim.flight_log import write_flight_log
        t, n = np.array(self.log_t), self.n
        logs = dict(true_state=(t, np.array(self.log_x)),
                    tension=(t, np.array(self.log_tension).reshape(-1, n)),
                    cable_taut=(t, np.array(self.log_taut).reshape(-1, n)),
                    commands=(t, np.array(self.log_commands).reshape(-1, 4 * n)))
        text = yaml_dump_typed(data=self.scenario, schema=type(self.scenario),
                               child_name="hwsim")
        write_flight_log(path, self.physics.params, self.layout, logs, scenario_text=text,
                         scenario_name="hwsim", start_unix_s=self.start_unix_s,
                         metadata={"hwsim": json.dumps(self.summary())}, source="hwsim")

    def close(self):
        for ep in self.drone_eps + [self.mocap_ep]:
            if ep is not None:
                ep.close()
        if self.pluto or self.crazyflie:
            for fw in self.firmware:
                fw.close()
        if self.feed_sock is not None:
            self.feed_sock.close()


def feed_text(bodies):
    """One mocap frame in the `motioncapture` mock backend's ``rigid_bodies`` syntax:
    "name(x,y,z,qw,qx,qy,qz);..." for [(name, p (m), R)] in the z-up world."""
    out = []
    for name, p, R in bodies:
        q = RotationMatrix.ProjectToRotationMatrix(np.asarray(R)).ToQuaternion()
        out.append(f"{name}(" + ",".join(repr(float(v)) for v in (
            p[0], p[1], p[2], q.w(), q.x(), q.y(), q.z())) + ")")
    return ";".join(out)


def serve(scenario, duration_s, output_dir=None, cuts=(), attacks_hz=0.0,
          meshcat=False):
    """Run hwsim until done or signalled; writes hwsim.json and the trajectory if asked."""
    sim = Hwsim(scenario, cuts=cuts, attacks_hz=attacks_hz)
    signal.signal(signal.SIGTERM, sim.stop)
    signal.signal(signal.SIGINT, sim.stop)
    try:
        if meshcat or scenario.hwsim.meshcat:
            sim.start_meshcat()
        if sim.pluto or sim.crazyflie:
            drones = ("PlutoX (MSP/TCP)" if sim.pluto else "Crazyflie (CRTP/UDP)") + " at " + \
                ", ".join(f"{f.address[0]}:{f.address[1]}" for f in sim.firmware)
        else:
            drones = "drones at " + ", ".join(f"{a[0]}:{a[1]}" for a, _ in sim.links)
        mocap = (f"mocap feed to {sim.feed_address[0]}:{sim.feed_address[1]}" if sim.feed else
                 f"mocap from {sim.mocap_address[0]}:{sim.mocap_address[1]} to the ground at "
                 f"{sim.ground[0]}:{sim.ground[1]}")
        sim.run(duration_s, ready=lambda: print(f"hwsim: ready; {drones}, {mocap}", flush=True))
    finally:
        sim.close()
        if output_dir:
            sim.write(output_dir)
    s = sim.summary()
    print("hwsim: " + ("never released: no ground station armed every drone"
                       if not s["released"] else
                       "crashed: " + s["crash_reason"] if s["crashed"] else
                       f"touchdown at {s['touchdown']['time_s']:.2f} s, sink "
                       f"{s['touchdown']['sink_speed_mps']:.2f} m/s" if s["touchdown"] else
                       f"flew {s['flight_s']:.2f} s") + f"; {s['deadline_misses']} deadline misses",
          file=sys.stderr, flush=True)
    return s
