"""``qpdrake hwsim``: the plant and each drone's firmware in realtime, behind the real wire.

It answers exactly as the drones and the mocap would (same addresses, same signed
MAVLink), so the ground station cannot tell it from hardware:

- one socket per drone at ``hardware.drones[i].address``: takes setpoints and
  arm/disarm commands, sends HEARTBEAT (2 Hz) and ATTITUDE telemetry;
- one mocap socket at ``hardware.mocap_address``: ATT_POS_MOCAP of every body at
  ``hwsim.mocap_rate_hz``;
- firmware per drone: arming state, tilt and thrust limits, setpoint timeout ->
  failsafe (level, fixed thrust), disarm after ``failsafe_disarm_s``; disarmed
  motors give neither thrust nor moment;
- faults on every datagram both ways: loss, latency, jitter (``hwsim`` fields),
  scheduled link cuts, and optional attack traffic for security tests.

Physics is held at the scenario's hover start until every drone is armed and has a
setpoint (a hand launch), then runs in realtime; the payload reaching the floor
ends it (touchdown, with its sink speed). The loop paces itself to absolute
deadlines at ``io_rate_hz`` and counts the ones it misses.
"""

import heapq
import json
import math
import os
import signal
import socket
import sys
import time
from dataclasses import dataclass
from functools import partial

import numpy as np
from pydrake.math import RollPitchYaw, RotationMatrix
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from ..model import dynamics
from ..model.attitude_pid import AttitudePid
from ..model.crash import CrashRules
from ..model.plant import PayloadQuadsPlant
from . import messages as msgs
from .mavwire import (LinkConfigError, MavEndpoint, load_key, mavlink, parse_address,
                      signing_timestamp)
from .pluto_profile import drone_profiles
from .pluto_sim import PlutoFirmware


class MotorGate(LeafSystem):
    """Zeroes a disarmed drone's thrust and moment (inputs ``thrust_moment`` 4n, ``armed`` n)."""

    def __init__(self, n):
        super().__init__()
        self.n = n
        self.DeclareVectorInputPort("thrust_moment", 4 * n)
        self.DeclareVectorInputPort("armed", n)
        self.DeclareVectorOutputPort("thrust_moment", 4 * n, self._calc)

    def _calc(self, context, output):
        u = self.get_input_port(0).Eval(context).reshape(self.n, 4)
        armed = self.get_input_port(1).Eval(context) > 0.5
        output.SetFromVector((u * armed[:, None]).ravel())


@dataclass
class LinkCut:
    """From flight time ``at_s`` on, drop drone ``drone``'s datagrams ("both" ways, or only
    "telemetry" to the ground); drone -1 means the mocap stream. "tcp" (Pluto mode) closes
    the drone's TCP connection once at ``at_s`` instead: its bridge must reconnect."""

    drone: int
    at_s: float
    direction: str = "both"


class Firmware:
    """One drone's flight-controller behaviour, as far as the ground station can see it."""

    def __init__(self, index, quad, settings):
        self.i, self.quad, self.s = index, quad, settings
        self.armed = False
        self.setpoint = None            # (roll, pitch, yaw, thrust fraction)
        self.setpoint_time = -math.inf
        self.failsafe_since = None
        self.events = []
        self._stamp = None
        self.reordered = 0              # setpoints ignored because a newer one was applied

    def event(self, t, what):
        """Log (flight time s, unix time s, what)."""
        self.events.append((round(t, 4), time.time(), what))

    def command(self, cmd, now, flight_t):
        kind, _forced = cmd
        if kind == "arm" and not self.armed:
            self.armed, self.failsafe_since = True, None
            self.event(flight_t, "armed")
        elif kind == "disarm" and self.armed:
            self.armed = False
            self.event(flight_t, "disarmed by command")

    def ready(self):
        """Armed and given a setpoint: the hand launch may let go."""
        return self.armed and self.setpoint is not None

    def summary(self):
        return dict(armed=self.armed, events=self.events, setpoints_reordered=self.reordered)

    def take_setpoint(self, sp, stamp_ms, now):
        """Apply a setpoint unless it is older (time_boot_ms) than the one applied last: a
        late datagram must not take the drone back to an old command."""
        if self._stamp is not None and (stamp_ms - self._stamp) % 2**32 > 2**31:
            self.reordered += 1
            return False
        self._stamp = stamp_ms
        self.setpoint, self.setpoint_time = sp, now
        if self.failsafe_since is not None and self.armed:
            self.failsafe_since = None
        return True

    def output(self, now, flight_t):
        """[roll, pitch, yaw (rad), thrust (N)] for the onboard PID."""
        if not self.armed or self.setpoint is None:
            return np.zeros(4)
        limit = math.radians(self.quad.max_tilt_deg)
        if now - self.setpoint_time > self.s.setpoint_timeout_s:
            if self.failsafe_since is None:
                self.failsafe_since = now
                self.event(flight_t, "setpoint timeout: failsafe")
            if now - self.failsafe_since > self.s.failsafe_disarm_s:
                self.armed = False
                self.event(flight_t, "failsafe: disarmed")
                return np.zeros(4)
            return np.array([0.0, 0.0, self.setpoint[2],
                             self.s.failsafe_thrust_fraction * self.quad.max_thrust])
        roll, pitch, yaw, frac = self.setpoint
        return np.array([min(max(roll, -limit), limit), min(max(pitch, -limit), limit), yaw,
                         min(max(frac, 0.0), 1.0) * self.quad.max_thrust])


class FaultyPipe:
    """Loss, latency and jitter on datagrams: ``push`` now, ``due`` when their time comes."""

    def __init__(self, settings, rng):
        self.s, self.rng = settings, rng
        self._heap, self._seq = [], 0
        self.dropped = 0

    def push(self, now, item):
        if self.s.loss > 0 and self.rng.random() < self.s.loss:
            self.dropped += 1
            return
        delay = self.s.latency_s + (self.rng.uniform(0, self.s.jitter_s) if self.s.jitter_s else 0)
        self._seq += 1
        heapq.heappush(self._heap, (now + delay, self._seq, item))

    def due(self, now):
        out = []
        while self._heap and self._heap[0][0] <= now:
            out.append(heapq.heappop(self._heap)[2])
        return out


class Hwsim:
    """The realtime hardware simulator for one scenario (module docstring)."""

    def __init__(self, scenario, cuts=(), attacks_hz=0.0, clock=time.monotonic):
        self.scenario = scenario
        hw, self.s = scenario.hardware, scenario.hwsim
        self.params = params = scenario.system.build()
        self.n = n = params.n
        hw.check(n)
        self.s.check()
        self.clock = clock
        self.links = hw.drone_links(n)
        self.ground = parse_address(hw.ground_address, "hardware.ground_address")
        self.mocap_address = parse_address(hw.mocap_address, "hardware.mocap_address")
        self.key = load_key(hw.key_file, "hardware.key_file") if hw.signing else None
        ground_peer = {self.ground: {255}}
        self.pluto = self.s.firmware == "pluto"
        self.feed = self.s.mocap_output == "feed"
        if attacks_hz and self.feed:
            raise LinkConfigError("--attacks_hz: needs hwsim.mocap_output: mavlink (the "
                                  "attacks imitate the mocap on the MAVLink wire)")
        for c in cuts:
            where = f"--cut_link {c.drone}@{c.at_s:g}:{c.direction}"
            if c.drone >= n:
                raise LinkConfigError(f"{where}: there is no drone {c.drone} (quads 0..{n - 1})")
            if c.drone >= 0 and (c.direction == "tcp") != self.pluto:
                raise LinkConfigError(f"{where}: " + (
                    "a PlutoX's link is TCP: cut it with ':tcp'" if self.pluto else
                    "':tcp' needs hwsim.firmware: pluto"))
        # Pluto mode: the bridges own the drones' MAVLink addresses; hwsim is the PlutoX.
        self.drone_eps = [] if self.pluto else [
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
        if self.pluto:
            self.firmware = [PlutoFirmware(i, q, prof, addr, partial(self._sense, i),
                                           self.s.pluto_battery_v,
                                           self.s.pluto_battery_drain_v_per_s,
                                           hw.allow_network)
                             for i, (q, (prof, addr)) in
                             enumerate(zip(params.quads, drone_profiles(hw, n)))]
        else:
            self.firmware = [Firmware(i, q, self.s) for i, q in enumerate(params.quads)]
        self.tcp_cuts_done = set()
        rng = np.random.default_rng(self.s.seed)
        self.inbound, self.outbound = FaultyPipe(self.s, rng), FaultyPipe(self.s, rng)
        self.cuts = list(cuts)
        self.cut_dropped = 0
        self.cut_started = {}           # "drone@at_s" -> unix time of its first dropped datagram
        self.attacks_hz = attacks_hz
        self.attacks_sent = dict(unsigned=0, bad_signature=0, replayed=0, foreign_address=0)
        self._history = []             # recent genuine mocap datagrams, for replay attacks
        self._build_physics()
        self.released_at = None        # wall time the physics started
        self.flight_t = 0.0
        self.touchdown = None
        self.crash = None
        self.misses = 0
        self.max_lateness = 0.0
        self.physics_s = 0.0            # wall time spent integrating, s
        self.physics_max_s = 0.0        # the longest single integration, s
        self.lateness = []              # per tick, s
        self.log_t, self.log_x = [], []
        self._stop = False
        self._meshcat = None

    # --- physics --------------------------------------------------------------------

    def _build_physics(self):
        sc, params = self.scenario, self.params
        b = DiagramBuilder()
        plant = b.AddNamedSystem("plant", PayloadQuadsPlant(params))
        pid = b.AddNamedSystem("attitude_pid", AttitudePid(params.quads))
        gate = b.AddNamedSystem("motors", MotorGate(self.n))
        b.Connect(pid.GetOutputPort("thrust_moment"), gate.get_input_port(0))
        b.Connect(gate.get_output_port(), plant.get_input_port())
        b.Connect(plant.GetOutputPort("state"), pid.GetInputPort("plant_state"))
        b.ExportInput(pid.GetInputPort("commands"), "commands")
        b.ExportInput(gate.get_input_port(1), "armed")
        self.diagram = b.Build()
        self.plant = plant
        self.simulator = Simulator(self.diagram)
        sim = sc.simulation
        ApplySimulatorConfig(sim.simulator_config, self.simulator)
        self.context = self.simulator.get_mutable_context()
        self.plant_context = plant.GetMyMutableContextFromRoot(self.context)
        start = sc.target if not sc.pilot.waypoints else sc.pilot.waypoints[0].position
        self.start_state = plant.HoverState(x0=start)
        plant.SetState(self.plant_context, self.start_state)
        self._cmd_port = self.diagram.get_input_port(0)
        self._armed_port = self.diagram.get_input_port(1)
        self._cmd_port.FixValue(self.context, np.zeros(4 * self.n))
        self._armed_port.FixValue(self.context, np.zeros(self.n))
        self.layout = plant.layout
        self._p = params.arrays()
        # The floor is a landing here, not a crash: touchdown is judged in _check.
        self.rules = CrashRules(params, self.layout, floor_z=None,
                                tilt_margin_deg=sc.simulation.tilt_margin_deg,
                                max_slack_s=sc.simulation.max_slack_s)
        self.simulator.Initialize()

    def state(self):
        return self.plant.GetState(self.plant_context)

    def _step_physics(self, now, needed):
        """Advance to ``now`` if ``needed`` (new commands to apply, or a frame to measure):
        between those moments nothing outside the plant can change or see it."""
        if self.touchdown or self.crash:
            return
        if self.released_at is None:
            if all(f.ready() for f in self.firmware):
                self.released_at = now
                for f in self.firmware:
                    f.event(0.0, "released (hand launch)")
            else:
                return
        self.flight_t = now - self.released_at
        if not needed:
            return
        # Up to now under the commands in force; what arrived since acts from now on
        # (late by at most one physics step, never early).
        t0 = time.perf_counter()
        self.simulator.AdvanceTo(self.flight_t)
        spent = time.perf_counter() - t0
        self.physics_s += spent
        self.physics_max_s = max(self.physics_max_s, spent)
        commands = np.concatenate([f.output(now, self.flight_t) for f in self.firmware])
        self._cmd_port.FixValue(self.context, commands)
        self._armed_port.FixValue(self.context, np.array([float(f.armed) for f in self.firmware]))

    def _check(self, t):
        x = self.plant_context.get_continuous_state_vector().CopyToVector()
        if np.all(np.isfinite(x)):
            # On the floor: the payload's centre of mass as low as it sits when resting there
            # (the ground station uses the same height to decide it has touched down).
            st = self.layout.unpack(x)
            floor = self.scenario.simulation.floor_z + self.scenario.hardware.touchdown_height_m
            if st.x0[2] <= floor:
                self.touchdown = dict(time_s=t, sink_speed_mps=float(-st.v0[2]))
                return
        why = self.rules.check_state(x) or self.rules.check_tension(
            t, self.plant.GetOutputPort("cable_tensions").Eval(self.plant_context))
        if why:
            self.crash = (t, why)

    # --- wire -----------------------------------------------------------------------

    def _sense(self, i):
        """Drone i's (roll, pitch, yaw, vertical speed) as its own sensors see them."""
        st = self.state()
        rpy = RollPitchYaw(RotationMatrix.ProjectToRotationMatrix(st.R[i]))
        vz = dynamics.quad_velocities(self._p, st)[i][2]
        return rpy.roll_angle(), rpy.pitch_angle(), rpy.yaw_angle(), float(vz)

    def _cut(self, drone, telemetry):
        if self.released_at is None:
            return False
        for c in self.cuts:
            if c.drone == drone and self.flight_t >= c.at_s and c.direction != "tcp" and \
                    (c.direction == "both" or telemetry):
                self.cut_started.setdefault(f"{drone}@{c.at_s}", time.time())
                return True
        return False

    def _receive(self, now):
        """Take the due commands; True if any reached a firmware (the physics must catch up)."""
        took = False
        if self.pluto:
            for c in self.cuts:
                if c.direction == "tcp" and self.released_at is not None and \
                        self.flight_t >= c.at_s and id(c) not in self.tcp_cuts_done:
                    self.tcp_cuts_done.add(id(c))
                    self.cut_started.setdefault(f"{c.drone}@{c.at_s}", time.time())
                    self.firmware[c.drone].drop_connection(self.flight_t)
            for fw in self.firmware:
                took |= fw.poll(now, self.flight_t)
            return took
        for i, ep in enumerate(self.drone_eps):
            for data, addr, _ in ep.recv_raw():
                if self._cut(i, telemetry=False):
                    self.cut_dropped += 1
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
            self.cut_dropped += 1
            return
        ep = self.mocap_ep if source < 0 else self.drone_eps[source]
        self.outbound.push(now, (source, ep.pack(msg)))

    def _send_due(self, now):
        for source, data in self.outbound.due(now):
            if source == "feed":
                self.feed_sock.sendto(data, self.feed_address)
                continue
            ep = self.mocap_ep if source < 0 else self.drone_eps[source]
            ep.send_bytes(data, self.ground)
            if source < 0:
                self._history.append((now, data))

    def _mocap_frame(self, now, now_unix):
        """Send every body's pose as it is at ``now`` (``now_unix`` on the unix clock)."""
        st = self.state()
        stamp = int(now_unix * 1e6)
        xq = dynamics.quad_positions(self._p, st)
        if self.feed:
            if self._cut(-1, telemetry=True):
                self.cut_dropped += 1
            else:
                # First line: the capture time (unix s), as a mocap SDK gives it with each
                # frame; then the mock backend's body text (mocap_bridge.FeedSource).
                self.outbound.push(now, ("feed", (f"{stamp * 1e-6!r}\n" + feed_text(
                    [("payload", st.x0, st.R0)] +
                    [(f"quad{i}", xq[i], st.R[i]) for i in range(self.n)])).encode()))
            if self._meshcat is not None:
                self._draw(st)
            return
        self.mocap_ep.mav.srcComponent = msgs.PAYLOAD_COMPONENT
        self._queue(now, -1, msgs.pose(stamp, st.x0, st.R0))
        for i in range(self.n):
            self.mocap_ep.mav.srcComponent = msgs.quad_component(i)
            self._queue(now, -1, msgs.pose(stamp, xq[i], st.R[i]))
        if self._meshcat is not None:
            self._draw(st)

    def _telemetry(self, now, heartbeat):
        if self.pluto:
            return           # a PlutoX answers MSP requests instead (pluto_sim.py)
        st = self.state()
        for i, fw in enumerate(self.firmware):
            if heartbeat:
                self._queue(now, i, msgs.drone_heartbeat(fw.armed, fw.failsafe_since is not None))
            rpy = RollPitchYaw(RotationMatrix.ProjectToRotationMatrix(st.R[i]))
            self._queue(now, i, msgs.attitude(self.flight_t * 1e3, rpy.roll_angle(),
                                              rpy.pitch_angle(), rpy.yaw_angle()))

    def _attack(self, now, k):
        """One hostile datagram to the ground, cycling through the kinds the ground must reject."""
        st = self.state()
        kind = ("unsigned", "bad_signature", "replayed", "foreign_address")[k % 4]
        msg = msgs.pose(int(time.time() * 1e6), st.x0 + [0.5, 0, 0], st.R0)
        if kind in ("unsigned", "bad_signature"):
            rogue = mavlink.MAVLink(None, srcSystem=self.scenario.hardware.mocap_system_id,
                                    srcComponent=msgs.PAYLOAD_COMPONENT)
            if kind == "bad_signature":
                rogue.signing.secret_key = os.urandom(32)
                rogue.signing.sign_outgoing = True
                rogue.signing.link_id = self.scenario.hardware.mocap_system_id
                rogue.signing.timestamp = signing_timestamp() + 1000
            self.mocap_ep.send_bytes(msg.pack(rogue), self.ground)
        elif kind == "replayed":
            old = [d for t, d in self._history if now - t > 0.5]
            if not old:
                return
            self.mocap_ep.send_bytes(old[-1], self.ground)
        else:
            if not hasattr(self, "_foreign"):
                self._foreign = MavEndpoint(("127.0.0.1", 0), {},
                                            system_id=self.scenario.hardware.mocap_system_id,
                                            key=self.key, signing=self.key is not None,
                                            link_id=99)
            self._foreign.send(msg, self.ground)
        self.attacks_sent[kind] += 1
        self._history = [(t, d) for t, d in self._history if now - t < 2.0]

    # --- meshcat --------------------------------------------------------------------

    def start_meshcat(self):
        from pydrake.geometry import Meshcat
        from ..sim.replay import add_geometry
        self._meshcat = Meshcat()
        add_geometry(self._meshcat, self.params)
        print(f"hwsim: Meshcat at {self._meshcat.web_url()}", flush=True)

    def _draw(self, st):
        from ..sim.replay import pose_bodies
        pose_bodies(self._meshcat.SetTransform, self._meshcat.SetProperty, self._p, st)

    # --- the loop -------------------------------------------------------------------

    def stop(self, *_):
        self._stop = True

    def run(self, duration_s, ready=None):
        """Serve until ``duration_s`` of flight has passed, the flight ended or stop() is called."""
        dt = 1.0 / self.s.io_rate_hz
        mocap_every = max(1, round(self.s.io_rate_hz / self.s.mocap_rate_hz))
        tele_every = max(1, round(self.s.io_rate_hz / self.s.telemetry_rate_hz))
        hb_every = max(1, round(self.s.io_rate_hz / 2.0))
        attack_every = round(self.s.io_rate_hz / self.attacks_hz) if self.attacks_hz else 0
        log_every = max(1, round(self.s.io_rate_hz / 100.0))
        if ready:
            ready()
        physics_dt = 1.0 / self.s.physics_rate_hz
        start, k, attacks, ended_at = self.clock(), 0, 0, None
        last_step, took = -math.inf, False
        while not self._stop:
            k += 1
            deadline = start + k * dt
            now = self.clock()
            if deadline > now:
                time.sleep(deadline - now)
            now = self.clock()
            # The frames taken this tick show the plant at ``now`` (physics is integrated
            # to it), so they are stamped with ``now`` on the unix clock, not with the
            # moment they are sent, milliseconds of integration later.
            now_unix = time.time()
            late = now - deadline
            self.max_lateness = max(self.max_lateness, late)
            if late > dt:
                self.misses += 1
            self.lateness.append(late)
            took = self._receive(now) or took
            frame_due = k % mocap_every == 0
            # Commands take effect when they arrive (within 1/physics_rate_hz), frames show
            # the state when taken; in between the plant runs on its own and nobody looks.
            if frame_due or (took and now - last_step >= physics_dt):
                self._step_physics(now, True)
                last_step, took = now, False
            else:
                self._step_physics(now, False)
            if frame_due:
                if self.released_at is not None:
                    self._check(self.flight_t)
                self._mocap_frame(now, now_unix)
            if k % tele_every == 0:
                self._telemetry(now, heartbeat=k % hb_every == 0)
            if attack_every and self.released_at is not None and ended_at is None and \
                    k % attack_every == 0:
                self._attack(now, attacks)
                attacks += 1
            self._send_due(now)
            if self.released_at is not None and k % log_every == 0:
                self.log_t.append(self.flight_t)
                self.log_x.append(self.layout.pack(self.state()))
            done = self.flight_t >= duration_s or self.crash or (
                self.released_at is not None and not any(f.armed for f in self.firmware)) or \
                self.touchdown
            if done and ended_at is None:
                ended_at = now
            if ended_at is not None and now - ended_at > 1.0:
                break          # keep answering a second more, so the ground sees the end

    def summary(self):
        return dict(
            released=self.released_at is not None,
            flight_s=self.flight_t,
            crashed=self.crash is not None,
            crash_reason=self.crash[1] if self.crash else None,
            crash_time_s=self.crash[0] if self.crash else None,
            touchdown=self.touchdown,
            firmware=self.s.firmware,
            drones=[dict(system_id=sid, **f.summary())
                    for f, (_, sid) in zip(self.firmware, self.links)],
            io_rate_hz=self.s.io_rate_hz,
            deadline_misses=self.misses,
            max_lateness_s=self.max_lateness,
            lateness_p99_s=float(np.percentile(self.lateness, 99)) if self.lateness else None,
            physics_s=self.physics_s,
            physics_max_s=self.physics_max_s,
            faults=dict(dropped_in=self.inbound.dropped, dropped_out=self.outbound.dropped,
                        cut=self.cut_dropped, cuts_started_unix_s=self.cut_started),
            attacks_sent=self.attacks_sent,
            rejected=[ep.counters.rejected for ep in self.drone_eps],
        )

    def write(self, output_dir):
        os.makedirs(output_dir, exist_ok=True)
        with open(os.path.join(output_dir, "hwsim.json"), "w") as f:
            json.dump(self.summary(), f, indent=2)
        np.savez_compressed(os.path.join(output_dir, "hwsim_trajectory.npz"),
                            t=np.array(self.log_t), true_state=np.array(self.log_x),
                            state_names=np.array(self.layout.names()))

    def close(self):
        for ep in self.drone_eps + [self.mocap_ep]:
            if ep is not None:
                ep.close()
        if self.pluto:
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


def parse_cut(text):
    """LinkCut from "DRONE@SECONDS[:telemetry]" (DRONE = quad index, or "mocap")."""
    try:
        who, _, rest = text.partition("@")
        at, _, direction = rest.partition(":")
        cut = LinkCut(-1 if who == "mocap" else int(who), float(at), direction or "both")
        if cut.direction not in ("both", "telemetry", "tcp") or cut.at_s < 0 or \
                (cut.drone < 0 and cut.direction == "tcp") or cut.drone < -1:
            raise ValueError
        return cut
    except ValueError:
        raise ValueError(f"--cut_link: expected DRONE@SECONDS[:telemetry|:tcp] like '1@4.0', "
                         f"got {text!r}") from None


def serve(scenario, duration_s, output_dir=None, cuts=(), attacks_hz=0.0,
          meshcat=False):
    """Run hwsim until done or signalled; writes hwsim.json and the trajectory if asked."""
    sim = Hwsim(scenario, cuts=cuts, attacks_hz=attacks_hz)
    signal.signal(signal.SIGTERM, sim.stop)
    signal.signal(signal.SIGINT, sim.stop)
    try:
        if meshcat or scenario.hwsim.meshcat:
            sim.start_meshcat()
        if sim.pluto:
            drones = "PlutoX (MSP/TCP) at " + ", ".join(f"{f.address[0]}:{f.address[1]}"
                                                        for f in sim.firmware)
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
