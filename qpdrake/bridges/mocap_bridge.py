"""``qpdrake mocap-bridge``: poses from the lab's motion capture -> signed ATT_POS_MOCAP to the ground.

It reads rigid bodies through the PyPI package ``motioncapture`` (one API over
Vicon, OptiTrack, Qualisys, VRPN and a mock stream), maps the configured names to
the scenario's bodies, and sends one ATT_POS_MOCAP per body and frame from
``hardware.mocap_address`` to the ground, signed, with component id 1 for the
payload and 2 + i for quad i (``messages.py``), exactly what ``qpdrake hwsim``
sends in rehearsals. The MAVLink side (addresses, system id, key, signing) comes
from the scenario, so it cannot disagree with the ground's; the mocap side
(backend, server, names, axes) from a small YAML file (``MocapConfig``,
``hardware/mocap.example.yaml``).

- Connect: the Vicon and OptiTrack clients can wait forever for a server that is
  not there, holding Python's GIL, so ``connect`` first tries in a child process it
  can kill after ``connect_timeout_s``; the error names the backend and address.
- Frames are published as they come, at the mocap's own rate. motioncapture's
  Python API gives no frame time, so ``FrameClock`` rebuilds each frame's capture
  time on the bridge's clock from the arrival times and the stream's ``rate_hz``
  (unix microseconds, strictly increasing), the same for every body of the frame.
  The ground measures the offset between clocks itself.
- A body missing from a frame (occluded, misspelt) is not sent, never the last pose
  again: the ground's watchdog must see it stale. No frame at all for
  ``stale_after_s``: logged (and its end), so a stale stream is seen on both sides.
- ``up_axis: y`` (OptiTrack Motive's default) turns every pose to z up.

Why a feed for the mock backend. motioncapture 1.1's ``mock`` backend serves the
fixed bodies of its ``rigid_bodies`` option (text ``name(x,y,z,qw,qx,qy,qz);...``)
at ``frequency``; nothing can move them. With ``feed_address`` set, the bridge takes
that option frame by frame from ``qpdrake hwsim`` (``hwsim.mocap_output: feed``, one
UDP datagram per frame: the capture time in unix seconds on the first line, as the
Vicon and NatNet SDKs give one with every frame, then that text), opens the mock
with it and reads the frame back through motioncapture, so rehearsals and tests
exercise the same library calls, types (float32 positions, Quaternion objects) and
mapping as a real backend. Frames with a capture time are stamped with it; hwsim's
loop can stall for tens of ms on a shared machine, and FrameClock, made for a
mocap's steady stream, would put such a burst of late frames on the wrong slots.
"""

import json
import math
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np
from ..common.yaml_files import load_typed_file
from ..sim.realtime import RealtimePriority

from ..link import messages as msgs
from ..link.mavwire import (LinkConfigError, MavEndpoint, bind_socket, load_key, parse_address,
                      rotation_wxyz)

BACKENDS = ("vicon", "optitrack", "qualisys", "vrpn", "mock")
# y-up (x, y, z) -> z-up (x, -z, y): a +90 deg turn about x.
_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


class MocapError(RuntimeError):
    """The mocap cannot be reached or configured; the message names backend and address."""


@dataclass
class MocapSource:
    """Where the poses come from."""

    # motioncapture backend: vicon | optitrack | qualisys | vrpn | mock.
    backend: str = "mock"
    # The mocap server's address (motioncapture's "hostname" option; "host:port" for VRPN).
    hostname: str = ""
    # Other motioncapture options, as text (e.g. qualisys "port"; mock "rigid_bodies").
    options: dict[str, str] = field(default_factory=dict)
    # Give up with an error naming backend and hostname if connecting takes longer, s.
    connect_timeout_s: float = 5.0
    # The stream's frame rate, Hz (set in the mocap software; the ground counts lost frames
    # at its scenario's mocap.rate_hz, which should be the same).
    rate_hz: float = 100.0
    # The stream's vertical axis: "z" or "y" (turned to z up).
    up_axis: str = "z"
    # No frame for this long is logged as a stale stream, s.
    stale_after_s: float = 0.1
    # mock only: take its bodies, frame by frame, from hwsim's feed at "IPv4:port" (module
    # docstring); empty: the fixed bodies of options.rigid_bodies.
    feed_address: str = ""


@dataclass
class RigidBodyNames:
    """Which rigid body in the mocap software is which body of the scenario (exact names)."""

    # The payload's rigid body (sent as component 1).
    payload: str = "payload"
    # Each quad's, in quad order (quad i is sent as component 2 + i).
    quads: list[str] = field(default_factory=list)


@dataclass
class MocapConfig:
    """The mocap bridge's configuration file."""

    # The mocap stream.
    mocap: MocapSource = field(default_factory=MocapSource)
    # Names of the rigid bodies.
    rigid_bodies: RigidBodyNames = field(default_factory=RigidBodyNames)

    def validate(self, n, where="mocap config"):
        m = self.mocap
        if m.backend not in BACKENDS:
            raise LinkConfigError(f"{where}: mocap.backend: expected one of {BACKENDS}, got "
                                  f"{m.backend!r}")
        if m.backend != "mock" and not m.hostname:
            raise LinkConfigError(f"{where}: mocap.hostname: the {m.backend} server's address "
                                  "is needed")
        if m.feed_address and m.backend != "mock":
            raise LinkConfigError(f"{where}: mocap.feed_address: only for backend mock")
        if m.feed_address:
            parse_address(m.feed_address, f"{where}: mocap.feed_address")
        for name in ("connect_timeout_s", "rate_hz", "stale_after_s"):
            if not getattr(m, name) > 0:
                raise LinkConfigError(f"{where}: mocap.{name}: must be positive, got "
                                      f"{getattr(m, name)}")
        if m.up_axis not in ("z", "y"):
            raise LinkConfigError(f"{where}: mocap.up_axis: expected 'z' or 'y', got "
                                  f"{m.up_axis!r}")
        names = [self.rigid_bodies.payload] + list(self.rigid_bodies.quads)
        if len(self.rigid_bodies.quads) != n:
            raise LinkConfigError(f"{where}: rigid_bodies.quads: {len(self.rigid_bodies.quads)}"
                                  f" names for the scenario's {n} quads")
        if not all(names) or len(set(names)) != len(names):
            raise LinkConfigError(f"{where}: rigid_bodies: names must be non-empty and "
                                  f"distinct, got {names}")
        return self


def load_mocap_config(path, n):
    """A checked MocapConfig from YAML; errors name the file and the field."""
    return load_typed_file(MocapConfig, path, LinkConfigError, "mocap config").validate(n, path)


def _motioncapture():
    try:
        import motioncapture
    except ImportError as e:       # a broken install, not a user error: say what is missing
        raise MocapError(f"the motioncapture package is not importable ({e}); "
                         "reinstall with ./scripts/bootstrap.sh") from None
    return motioncapture


_PROBE = """
import json, sys
import motioncapture
motioncapture.connect(sys.argv[1], json.loads(sys.argv[2]))
print("connected", flush=True)
"""


def connect(backend, options, timeout_s):
    """``motioncapture.connect(backend, options)``, or MocapError within ``timeout_s``.

    motioncapture's clients hold Python's GIL while they wait in connect (a helper
    thread cannot time them out: the whole process stops), so a real backend is first
    tried in a child process that can be killed; only once that child connected does
    this process connect. The mock never waits."""
    mc = _motioncapture()
    where = f"{backend} at {options.get('hostname', '(no hostname)')!r}"
    if backend != "mock":
        try:
            probe = subprocess.run([sys.executable, "-c", _PROBE, backend, json.dumps(options)],
                                   capture_output=True, text=True, timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise MocapError(f"mocap {where}: no answer within {timeout_s:g} s (is the mocap "
                             "software running and streaming, and the address right?)") from None
        if probe.returncode != 0 or "connected" not in probe.stdout:
            why = (probe.stderr.strip().splitlines() or ["it exited with "
                                                         f"{probe.returncode}"])[-1]
            raise MocapError(f"mocap {where}: {why}")
    try:
        return mc.connect(backend, options)
    except Exception as e:           # the library raises plain RuntimeErrors
        raise MocapError(f"mocap {where}: {e}") from None


class FrameClock:
    """Capture times of a stream's frames, rebuilt from their arrival times and its rate.

    motioncapture gives no frame time, and arrival times carry the network's and this
    process's jitter: stamped as they arrive, frames 10 ms apart at 100 Hz came 5-15 ms
    apart, and the ground's finite-difference velocities were off by 0.1 m/s (measured
    in the bridged rehearsal). A mocap's frames are taken on a steady clock, so frame k
    was taken at ``offset + k / rate_hz``: ``offset`` is the smallest (arrival - k /
    rate_hz) over the last ``window_s`` (the frames that waited least; it follows any
    drift between the clocks), and k comes from the arrival, allowing for lost frames.
    Arrival jitter up to 3/4 of a period maps to the right k; a later frame is taken for
    the next grid slot after the previous one, so stamps always grow. A stamp is never
    after its arrival, nor more than 3/4 of a period before it plus the least latency in
    the window, whatever the rate: a wrong ``rate_hz`` costs smoothness, never age."""

    def __init__(self, rate_hz, window_s=1.0):
        self.period = 1.0 / rate_hz
        self.window = max(2, round(window_s * rate_hz))
        self._recent = []           # (k, arrival - k * period), newest last
        self.k = None

    def stamp(self, arrival):
        """The capture time (unix s) of a frame that arrived at ``arrival``."""
        if self.k is None:
            self.k, offset = 0, arrival
        else:
            offset = min(o for _, o in self._recent)
            k = math.floor((arrival - offset) / self.period + 0.25)
            self.k = max(k, self.k + 1)
        self._recent.append((self.k, arrival - self.k * self.period))
        del self._recent[:-self.window]
        offset = min(offset, self._recent[-1][1])
        return offset + self.k * self.period


def read_bodies(mc):
    """{name: (position (3,), quaternion [w, x, y, z])} of a connected motioncapture stream."""
    out = {}
    for name, body in mc.rigidBodies.items():
        q = body.rotation
        out[name] = (np.array(body.position, dtype=float), np.array([q.w, q.x, q.y, q.z], float))
    return out


class StreamSource:
    """Frames from a real backend (or a fixed mock): a reader thread waits for each frame
    and hands it over with its arrival time, so the publisher can notice a stream that
    stopped. (The mock releases the GIL while it waits for a frame, measured; a backend
    that did not would delay the stale message until its next frame, never a pose.)"""

    def __init__(self, m):
        options = dict(m.options)
        if m.hostname:
            options["hostname"] = m.hostname
        if m.backend == "mock":
            options.setdefault("frequency", str(m.rate_hz))
        self.mc = connect(m.backend, options, m.connect_timeout_s)
        self.frames = queue.Queue(maxsize=16)
        self.error = None
        self._stop = False
        self.thread = threading.Thread(target=self._read, name="mocap-reader", daemon=True)
        self.thread.start()

    def _read(self):
        while not self._stop:
            try:
                self.mc.waitForNextFrame()
                frame = (time.time(), read_bodies(self.mc))
            except Exception as e:
                self.error = e
                return
            try:
                self.frames.put_nowait(frame)
            except queue.Full:
                pass                # the publisher is behind: it takes the newest anyway

    def next(self, timeout_s):
        """(arrival unix time, bodies) of the newest frame, or None after ``timeout_s``."""
        if self.error is not None:
            raise MocapError(f"mocap stream failed: {self.error}")
        try:
            frame = self.frames.get(timeout=timeout_s)
        except queue.Empty:
            return None
        while True:
            try:
                frame = self.frames.get_nowait()
            except queue.Empty:
                return frame

    def close(self):
        self._stop = True


class FeedSource:
    """The mock backend, its bodies fed frame by frame by ``qpdrake hwsim`` (module docstring).

    ``next`` gives (arrival, bodies, capture time); a datagram without a readable
    capture time counts in ``bad_frames`` and gives a frame with no bodies."""

    def __init__(self, m, allow_network=False):
        self.m = m
        address = parse_address(m.feed_address, "mocap.feed_address")
        self.sock = bind_socket(socket.SOCK_DGRAM, address, allow_network, "mocap.feed_address")
        self.bad_frames = 0
        self.mc = _motioncapture()

    def next(self, timeout_s):
        self.sock.settimeout(timeout_s)
        try:
            data = self.sock.recv(65536)
        except (socket.timeout, BlockingIOError):
            return None
        arrival = time.time()
        try:
            head, sep, bodies = data.decode("ascii").partition("\n")
            captured = float(head) if sep else math.nan
            if not sep or not math.isfinite(captured) or abs(captured - arrival) > 60:
                raise ValueError("no capture time")
            # The mock never blocks in connect (no timeout needed); it waits 1 us.
            mc = self.mc.connect("mock", {"rigid_bodies": bodies, "frequency": "1000000"})
            mc.waitForNextFrame()
            return arrival, read_bodies(mc), captured
        except (RuntimeError, ValueError, UnicodeDecodeError):
            self.bad_frames += 1
            return arrival, {}, None

    def close(self):
        self.sock.close()


class MocapBridge:
    """Publishes each frame's bodies to the ground (module docstring)."""

    def __init__(self, scenario, config, source=None):
        hw = scenario.hardware
        self.n = n = scenario.system.build().n
        hw.validate(n)
        self.config = config.validate(n)
        self.names = [config.rigid_bodies.payload] + list(config.rigid_bodies.quads)
        self.labels = ["payload"] + [f"quad {i}" for i in range(n)]
        self.ground = parse_address(hw.ground_address, "hardware.ground_address")
        key = load_key(hw.key_file, "hardware.key_file") if hw.signing else None
        m = config.mocap
        self.source = source or (FeedSource(m, hw.allow_network) if m.feed_address
                                 else StreamSource(m))
        self.endpoint = MavEndpoint(parse_address(hw.mocap_address, "hardware.mocap_address"),
                                    {}, system_id=hw.mocap_system_id, key=key,
                                    signing=hw.signing, link_id=hw.mocap_system_id,
                                    allow_network=hw.allow_network,
                                    where="hardware.mocap_address")
        self.where = f"{m.backend} at {m.hostname or m.feed_address or 'mock'}"
        self.clock = FrameClock(m.rate_hz)
        self._arrivals, self._rate_warned = [], False
        self.frames = 0
        self.sent = [0] * (n + 1)
        self.missing = [0] * (n + 1)
        self.invalid = [0] * (n + 1)
        self._absent = [False] * (n + 1)
        self._stamp = 0
        self.last_frame = None
        self.stale_since = None
        self.stale_periods = []          # [(start unix s, duration s)]
        self.events = []

    def _event(self, text):
        self.events.append((time.time(), text))
        print(f"mocap-bridge: {text}", file=sys.stderr, flush=True)

    def _convert(self, p, q):
        R = rotation_wxyz(q)
        if self.config.mocap.up_axis == "y":
            return _Y_UP @ p, _Y_UP @ R @ _Y_UP.T
        return p, R

    def publish(self, arrival, bodies, captured=None):
        """Send one frame's bodies to the ground, stamped with ``captured`` (unix s) when
        the source gives the capture time, else with FrameClock's; returns how many
        were sent."""
        self.frames += 1
        self._arrivals.append(arrival)
        if len(self._arrivals) > 100:
            del self._arrivals[0]
            rate = 100 / (arrival - self._arrivals[0])
            if abs(rate / self.config.mocap.rate_hz - 1) > 0.1 and not self._rate_warned:
                self._rate_warned = True
                self._event(f"the stream runs at {rate:.0f} Hz but mocap.rate_hz is "
                            f"{self.config.mocap.rate_hz:g}: set it to the mocap's rate")
        if self.frames == 1:
            self._event(f"first frame from {self.where}: {len(bodies)} rigid bodies "
                        f"({', '.join(sorted(bodies)) or 'none'})")
        t = captured if captured is not None else self.clock.stamp(arrival)
        self._stamp = max(int(t * 1e6), self._stamp + 1)
        sent = 0
        for b, (name, label) in enumerate(zip(self.names, self.labels)):
            if name not in bodies:
                self.missing[b] += 1
                if not self._absent[b]:
                    self._absent[b] = True
                    self._event(f"rigid body {name!r} ({label}) not in the frame: not sent "
                                f"(the frame has: {', '.join(sorted(bodies)) or 'nothing'})")
                continue
            p, q = bodies[name]
            if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q)) and
                    abs(np.linalg.norm(q) - 1) < 1e-3):
                self.invalid[b] += 1
                continue
            if self._absent[b]:
                self._absent[b] = False
                self._event(f"rigid body {name!r} ({label}) seen again")
            pos, R = self._convert(p, q)
            self.endpoint.mav.srcComponent = (msgs.PAYLOAD_COMPONENT if b == 0 else
                                              msgs.quad_component(b - 1))
            self.endpoint.send(msgs.pose(self._stamp, pos, R), self.ground)
            self.sent[b] += 1
            sent += 1
        return sent

    def step(self):
        """Wait for the next frame (at most stale_after_s) and publish it."""
        m = self.config.mocap
        frame = self.source.next(m.stale_after_s)
        now = time.time()
        if frame is None:
            if self.stale_since is None and self.last_frame is not None:
                self.stale_since = self.last_frame
                self._event(f"no frame from {self.where} for {now - self.last_frame:.2f} s: "
                            "nothing sent (the ground's watchdog sees the poses stale)")
            return False
        if self.stale_since is not None:
            gap = frame[0] - self.stale_since
            self.stale_periods.append((self.stale_since, gap))
            self._event(f"frames from {self.where} again after {gap:.2f} s")
            self.stale_since = None
        self.last_frame = frame[0]
        self.publish(*frame)
        return True

    def summary(self):
        return dict(source=self.where, frames=self.frames,
                    bodies={name: dict(body=label, sent=s, missing=m, invalid=v)
                            for name, label, s, m, v in zip(self.names, self.labels, self.sent,
                                                            self.missing, self.invalid)},
                    stale_periods=[dict(start_unix_s=s, duration_s=d)
                                   for s, d in self.stale_periods],
                    stale_now=self.stale_since is not None,
                    bad_feed_frames=getattr(self.source, "bad_frames", 0),
                    events=[dict(unix_s=t, what=w) for t, w in self.events])

    def close(self):
        self.source.close()
        self.endpoint.close()


def serve(scenario, config, duration_s=math.inf, output_dir=None):
    """Publish until the duration or SIGINT/SIGTERM, under realtime scheduling where the OS
    grants it (sim/realtime.py); writes mocap_bridge.json if asked."""
    bridge = MocapBridge(scenario, config)
    stop = []
    old = {s: signal.signal(s, lambda *_: stop.append(1)) for s in (signal.SIGINT,
                                                                    signal.SIGTERM)}
    start = time.monotonic()
    rt = RealtimePriority(scenario.hardware.realtime_priority, "qpdrake mocap-bridge")
    try:
        with rt:
            print(f"mocap-bridge: ready; {bridge.where} -> the ground at {bridge.ground[0]}:"
                  f"{bridge.ground[1]} from {bridge.endpoint.address[0]}:"
                  f"{bridge.endpoint.address[1]}", flush=True)
            while not stop and time.monotonic() - start < duration_s:
                bridge.step()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        bridge.close()
        summary = dict(bridge.summary(), realtime_scheduling=rt.granted)
        if output_dir:
            os.makedirs(output_dir, exist_ok=True)
            with open(os.path.join(output_dir, "mocap_bridge.json"), "w") as f:
                json.dump(summary, f, indent=2)
    return summary
