"""The cflib side of ``qpdrake crazyflie-bridge``: one Crazyflie's link, its sender thread,
and the pure functions that check what comes back from the drone.

Every cflib call runs on the drone's own worker thread (``CrazyflieLink``): cflib's radio
queue can block a send for up to 2 s, and the bridge's main loop (the ground, every other
drone) must never wait for that. The main loop only *posts*: the newest setpoint and pose
each into a single slot (a newer value replaces an unsent one: after a blocked send comes
the newest value, never a backlog), arm / disarm / e-stop into an ordered queue. What the
worker learns (connects, drops) comes back through ``news`` for the ground.

A test double works: any object with the cflib ``Crazyflie`` methods and callers used
here (commander, supervisor, extpos, param, log, ``add_port_callback``, ``open_link``,
``close_link``); ``threaded=False`` does the worker's work inline, on a hand clock.
"""

import collections
import glob
import ipaddress
import math
import numbers
import os
import threading
import time
from array import array
from urllib.parse import urlsplit

# The firmware's commander watchdog: no setpoint this long -> it levels out keeping the
# last thrust (s), and this long -> it stops the motors (s) (crazyflie-firmware
# commander.c COMMANDER_WDT_TIMEOUT_STABILIZE / _SHUTDOWN).
FIRMWARE_LEVEL_S, FIRMWARE_CUT_S = 0.5, 2.0
# Longest a connect (TOCs, parameters, the yaw-mode read-back) may take, s.
CONNECT_TIMEOUT_S = 10.0
# Reconnect back-off: first delay and the longest, s (on the worker: no other drone waits).
BACKOFF_FIRST_S, BACKOFF_MAX_S = 0.1, 2.0
# Telemetry: one log block every LOG_PERIOD_MS (ms): 3 x float deg, float V, uint16, the
# estimate's float z (m, the mocap frame: extpose feeds it) and vz (m/s, z up) = 26 bytes,
# cflib's log payload exactly (LogConfig.MAX_LEN; 30 with the block id and time stamp).
# Each with the range a believable value lies in (Telemetry's order and units): angles
# +-180 deg, a 1S LiPo (4.2 V full) 0..5 V, a uint16, and |z| 100 m, |vz| 20 m/s (past
# those the firmware's Kalman resets itself anyway).
LOG_PERIOD_MS = 20
LOG_VARIABLES = (("stabilizer.roll", "float", -180.0, 180.0),
                 ("stabilizer.pitch", "float", -180.0, 180.0),
                 ("stabilizer.yaw", "float", -180.0, 180.0), ("pm.vbat", "float", 0.0, 5.0),
                 ("supervisor.info", "uint16_t", 0, 0xFFFF),
                 ("stateEstimate.z", "float", -100.0, 100.0),
                 ("stateEstimate.vz", "float", -20.0, 20.0))
# The yaw mode parameter: 1 = absolute angle (the ground's yaw is a heading), 0 = rate.
YAW_MODE_PARAM, YAW_MODE_ABSOLUTE = "flightmode.stabModeYaw", 1
# supervisor.info bits (cflib supervisor.py BIT_*).
BIT_IS_ARMED, BIT_IS_TUMBLED, BIT_IS_LOCKED, BIT_IS_CRASHED = 1, 5, 6, 7
# Supervisor answer to CMD_ARM_SYSTEM (0x01 with the response bit 0x80).
_ARM_RESPONSE = 0x81
_SUPERVISOR_PORT = 0x09          # cflib CRTPPort.SUPERVISOR


class CrazyflieError(RuntimeError):
    """A Crazyflie could not be reached or set up; the message names the drone and URI."""


Telemetry = collections.namedtuple("Telemetry", "roll_deg pitch_deg yaw_deg vbat_v info z_m "
                                   "vz_mps")
Telemetry.__doc__ = ("One checked log block: stabilizer roll, pitch, yaw (deg, the firmware's "
                     "frame), battery (V), supervisor.info bit field, the estimate's z (m) and "
                     "vz (m/s, z up).")


# --- pure functions: the mapping both ways and the checks ---------------------------


def setpoint_args(roll, pitch, yaw, units):
    """cflib ``send_setpoint`` arguments (roll deg, pitch deg, yaw deg, thrust units) for a
    Drake roll-pitch-yaw (rad, z-up world, FLU body; positive pitch dips the nose).

    The one place the sign convention lives: cflib negates pitch in the packet and the
    firmware compares it with its legacy (pitch-inverted) attitude, so a positive argument
    dips the nose as a positive Drake pitch does; roll and the absolute yaw
    (flightmode.stabModeYaw = 1) need no sign."""
    return math.degrees(roll), math.degrees(pitch), math.degrees(yaw), int(units)


def attitude_from_telemetry(t):
    """Drake roll, pitch, yaw (rad, z-up world) of a Telemetry: the firmware logs
    stabilizer.pitch in its legacy frame, positive nose up (the inverse of setpoint_args)."""
    return math.radians(t.roll_deg), -math.radians(t.pitch_deg), math.radians(t.yaw_deg)


def _real(v):
    """``v`` as a finite float, or None (bools, strings, None, NaN, inf are not numbers)."""
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        return None
    try:
        f = float(v)
    except (TypeError, ValueError, OverflowError):
        return None
    return f if math.isfinite(f) else None


def decode_telemetry(data):
    """A Telemetry from one cflib log block (its ``data`` dict), or None when it is not a
    dict, lacks a variable, or carries a non-number, a non-finite value, an angle beyond
    +-180 deg, a voltage outside 0..5 V, an info field outside uint16, |z| over 100 m or
    |vz| over 20 m/s."""
    if not isinstance(data, dict):
        return None
    values = []
    for name, kind, lo, hi in LOG_VARIABLES:
        v = data.get(name)
        if kind != "float":        # an integer field: an int (never a bool), else refused
            v = int(v) if isinstance(v, numbers.Integral) and not isinstance(v, bool) else None
        v = _real(v)
        if v is None or not lo <= v <= hi:
            return None
        values.append(v if kind == "float" else int(v))
    return Telemetry(*values)


def decode_arm_response(data):
    """The supervisor's answer to an arming request as is_armed (bool), or None if ``data``
    (a CRTP payload) is something else: [0x81, success, is_armed]."""
    if not isinstance(data, (bytes, bytearray)) or len(data) < 3 or data[0] != _ARM_RESPONSE:
        return None
    return bool(data[1]) and bool(data[2])


def info_bit(info, bit):
    """Whether ``bit`` of a supervisor.info field is set."""
    return bool((info >> bit) & 1)


def check_uri(uri, allow_network, where):
    """Refuse a cflib URI that is malformed or (udp/tcp) leaves loopback without
    ``hardware.allow_network``; radio and usb URIs are local devices."""
    parts = urlsplit(uri)
    if parts.scheme in ("radio", "usb"):
        return uri
    if parts.scheme not in ("udp", "tcp"):
        raise ValueError(f"{where}: expected a cflib URI like 'radio://0/80/2M/E7E7E7E7E1' or "
                         f"'udp://127.0.0.1:19850', got {uri!r}")
    try:
        host, port = ipaddress.ip_address(parts.hostname or ""), parts.port
    except ValueError:
        host = port = None
    if host is None or not port:
        raise ValueError(f"{where}: expected '{parts.scheme}://IPv4:port', got {uri!r}")
    if not allow_network and not host.is_loopback:
        raise ValueError(f"{where}: {host} is not loopback; set hardware.allow_network: true "
                         "to reach a Crazyflie over a real network")
    return uri


_DRIVERS_READY = []


def init_drivers():
    """cflib's link drivers, once per process (init_drivers appends to a list each call)."""
    if not _DRIVERS_READY:
        import cflib.crtp
        cflib.crtp.init_drivers()
        _DRIVERS_READY.append(True)


def real_crazyflie(cache_dir):
    """A stock cflib Crazyflie with its TOC cache in ``cache_dir`` (created if missing)."""
    from cflib.crazyflie import Crazyflie
    init_drivers()
    os.makedirs(cache_dir, exist_ok=True)
    return Crazyflie(rw_cache=cache_dir)


def _percentiles(values):
    """(p50, p99) of ``values``, or (None, None) when empty."""
    s = sorted(values)
    return (s[len(s) // 2], s[math.ceil(0.99 * len(s)) - 1]) if s else (None, None)


class CrazyflieLink:
    """One Crazyflie: connect and reconnect, the sender, telemetry (module docstring).

    ``cf``: the cflib Crazyflie (or a double); ``uri``; ``where``: how errors name the
    drone; ``clock``: the bridge's clock (s), for back-off and telemetry stamps;
    ``cache_dir``: cflib's TOC cache (for the cold / cached connect record)."""

    def __init__(self, cf, uri, where, clock=time.monotonic, cache_dir=None, threaded=True,
                 connect_timeout_s=CONNECT_TIMEOUT_S):
        self.cf, self.uri, self.where, self.clock = cf, uri, where, clock
        self.cache_dir, self.threaded, self.connect_timeout_s = cache_dir, threaded, \
            connect_timeout_s
        self.news = collections.deque()      # texts for the ground, drained by the bridge
        self.connected = False               # link up and set up (yaw mode verified)
        self.down_since = clock()            # bridge clock when the link went down, s
        self.last_outage_s = None            # how long the last drop lasted, s
        self.connects, self.drops = [], 0    # per connect: seconds taken and cache state
        self.telemetry = None                # (Telemetry, bridge clock s) newest accepted
        self.arm_ack = None                  # is_armed of the newest supervisor answer
        # Counts: log blocks refused, e-stops, send_setpoint and send_extpose calls made, and
        # cflib calls that raised.
        self.telemetry_rejected = self.estop_sent = self.sent = self.extposes = self.errors = 0
        self.send_cost = array("d")          # duration of each send_setpoint call, s
        self.latency = array("d")            # ground setpoint arrival -> its send, s
        self.intervals = array("d")          # between consecutive sends under 0.5 s, s
        self.log_config = None
        self._last_send = self._last_arrival = None
        self._cv = threading.Condition()
        self._commands = collections.deque()
        self._setpoint = None                # (args, ground arrival monotonic s or None)
        self._pose = self._thread = None     # pose: (x, y, z, qx, qy, qz, qw)
        self._stop = self._closing = False
        self._retry_at, self._backoff = 0.0, BACKOFF_FIRST_S
        self._events = {k: threading.Event() for k in ("full", "failed", "yaw")}
        self._fail_text, self._yaw_read = "", None
        self._fail_reason = None             # why the last reconnect failed
        cf.fully_connected.add_callback(lambda uri: self._events["full"].set())
        cf.connection_failed.add_callback(self._on_failed)
        # cflib calls ``disconnected`` then ``connection_lost`` (with the reason) for every
        # unintended drop, and ``disconnected`` alone only when we close: one hook suffices.
        cf.connection_lost.add_callback(self._on_lost)
        cf.param.add_update_callback(group=YAW_MODE_PARAM.split(".")[0],
                                     name=YAW_MODE_PARAM.split(".")[1], cb=self._on_yaw)
        cf.add_port_callback(_SUPERVISOR_PORT, self._on_supervisor)

    # --- callbacks from cflib's threads (flags and counters only) ---------------------

    def _on_failed(self, uri, message):
        """cflib: the connect failed (its message's first line kept)."""
        self._fail_text = str(message).strip().splitlines()[0] if message else "failed"
        self._events["failed"].set()

    def _on_lost(self, uri, message):
        """cflib: the link dropped; the worker reconnects at once, then with back-off."""
        if self._closing or not self.connected:
            return
        self.connected = False
        self.drops += 1
        self.down_since = self.clock()
        self._retry_at = self.down_since           # the first attempt goes at once
        self._backoff = BACKOFF_FIRST_S
        why = (str(message).strip().splitlines() or ["?"])[0][:60]   # cflib adds a traceback
        self.news.append(f"link to the Crazyflie lost ({why}); reconnecting")
        if self.threaded:
            self._wake()

    def _on_yaw(self, name, value):
        """cflib: flightmode.stabModeYaw read (text, as cflib gives values)."""
        self._yaw_read = value
        self._events["yaw"].set()

    def _on_supervisor(self, pk):
        """cflib: a supervisor packet; its answer to an arming request is kept."""
        armed = decode_arm_response(getattr(pk, "data", b""))
        if armed is not None:
            self.arm_ack = armed

    def _on_log(self, timestamp, data, logconf):
        """cflib: one log block; kept only if decode_telemetry accepts it."""
        t = decode_telemetry(data)
        if t is None:
            self.telemetry_rejected += 1
        else:
            self.telemetry = (t, self.clock())

    def _on_log_error(self, logconf, message):
        """cflib: the Crazyflie refused the log block."""
        self.news.append(f"telemetry log refused by the Crazyflie: {str(message)[:60]}")

    # --- connecting (on the worker) ----------------------------------------------------

    def _connect_once(self):
        """Open the link, wait for its TOCs and parameters, set and read back the absolute
        yaw mode, start the telemetry log. Raises CrazyflieError naming the drone and URI."""
        for e in self._events.values():
            e.clear()
        self._fail_text, self._yaw_read, self.telemetry = "", None, None
        cached = bool(self.cache_dir and glob.glob(os.path.join(self.cache_dir, "*.json")))
        t0 = time.monotonic()
        end = t0 + self.connect_timeout_s
        where = f"{self.where}: the Crazyflie at {self.uri}"
        self.cf.open_link(self.uri)
        while not self._events["full"].is_set():
            if self._events["failed"].is_set():
                raise CrazyflieError(f"{where}: connection failed ({self._fail_text})")
            if time.monotonic() > end or self._closing:     # closing: stop waiting now
                raise CrazyflieError(f"{where}: no answer within {self.connect_timeout_s:g} s")
            self._events["full"].wait(0.01)
        # The parameter download reported the old value already: only the write's echo counts.
        self._events["yaw"].clear()
        self._yaw_read = None
        self.cf.param.set_value(YAW_MODE_PARAM, YAW_MODE_ABSOLUTE)
        while str(self._yaw_read).strip() not in ("1", "1.0"):
            if time.monotonic() > end or self._closing:
                raise CrazyflieError(f"{where}: {YAW_MODE_PARAM} read back "
                                     f"{self._yaw_read!r} within {self.connect_timeout_s:g} s, "
                                     f"expected {YAW_MODE_ABSOLUTE} (absolute yaw)")
            self._events["yaw"].wait(0.01)
            self._events["yaw"].clear()
        from cflib.crazyflie.log import LogConfig
        conf = LogConfig("qpdrake", LOG_PERIOD_MS)
        for name, kind, _, _ in LOG_VARIABLES:
            conf.add_variable(name, kind)
        conf.data_received_cb.add_callback(self._on_log)
        conf.error_cb.add_callback(self._on_log_error)
        try:
            self.cf.log.add_config(conf)
        except (KeyError, AttributeError) as e:
            raise CrazyflieError(f"{where}: telemetry log refused ({e}); firmware too old "
                                 "for supervisor.info?") from None
        conf.start()
        self.log_config = conf
        # Up from here: a drop from now on reaches _on_lost, an earlier one shows as no link.
        self.connected = True
        if getattr(self.cf, "link", True) is None:
            self.connected = False
            raise CrazyflieError(f"{where}: the link dropped while connecting")
        self.connects.append(dict(s=round(time.monotonic() - t0, 4),
                                  toc_cache="cached" if cached else "cold"))

    def connect(self):
        """The first connect, blocking the caller (start-up): raises CrazyflieError."""
        try:
            self._connect_once()
        except Exception as e:
            self._close_cf()
            if isinstance(e, CrazyflieError):
                raise
            raise CrazyflieError(f"{self.where}: the Crazyflie at {self.uri}: {e}") from None
        self.news.append(f"connected to the Crazyflie at {self.uri}")
        if self.threaded:
            self._thread = threading.Thread(target=self._run, daemon=True,
                                            name=f"crazyflie-sender {self.uri}")
            self._thread.start()

    def _reconnect(self):
        """One reconnect attempt when due (on the worker), said once per reason if it fails."""
        now = self.clock()
        if self.connected or self._closing or now + 1e-9 < self._retry_at:
            return
        try:
            self._close_cf()
            self._connect_once()
        except Exception as e:                 # CrazyflieError or cflib's own
            self._retry_at = self.clock() + self._backoff
            self._backoff = min(2 * self._backoff, BACKOFF_MAX_S)
            why = str(e).rsplit(": ", 1)[-1][:60]
            if why != self._fail_reason:       # said once per reason, not every retry
                self._fail_reason = why
                self.news.append(f"reconnect failed ({why}); retrying")
            return
        self._fail_reason = None
        self.last_outage_s = self.clock() - self.down_since
        self.news.append(f"reconnected to the Crazyflie after {self.last_outage_s:.2f} s")

    def _close_cf(self):
        """cflib's close_link (a zero setpoint if the link is up), never raising."""
        try:
            self.cf.close_link()
        except Exception:
            self.errors += 1

    # --- posting (main loop; never blocks on cflib) ------------------------------------

    def _wake(self):
        """The worker has work: notify it, or (not threaded) do it now."""
        if self.threaded:
            with self._cv:
                self._cv.notify()
        else:
            self.service()

    def post_setpoint(self, args, arrival=None):
        """Send ``args`` (setpoint_args) next, replacing any unsent one; ``arrival``: when
        the ground's setpoint behind it arrived (time.monotonic s), for the latency."""
        with self._cv:
            self._setpoint = (args, arrival)
        self._wake()

    def post_pose(self, pose):
        """Send this extpose (x, y, z m, qx, qy, qz, qw) next, replacing an unsent one."""
        with self._cv:
            self._pose = tuple(pose)
        self._wake()

    def request(self, command):
        """Queue "arm", "disarm" or "estop"; any unsent setpoint is dropped (it was meant
        for the state before the command)."""
        with self._cv:
            self._commands.append(command)
            self._setpoint = None
        self._wake()

    def pump(self):
        """Not threaded: the worker's round now (reconnects need one without a post)."""
        if not self.threaded:
            self.service()

    # --- the worker ----------------------------------------------------------------------

    def _run(self):
        """The worker thread: serve whenever something is posted, until closed."""
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._stop or self._commands or
                                  self._setpoint is not None or self._pose is not None or
                                  not self.connected, timeout=0.05)
                if self._stop and (not self._commands or not self.connected):
                    return                     # what is queued cannot go out without a link
            self.service()
            if not self.connected:
                time.sleep(0.01)               # reconnect waits pace themselves

    def _call(self, fn, *args):
        """``fn(*args)``; False (counted, the first three said) if cflib raised."""
        try:
            fn(*args)
            return True
        except Exception as e:                 # cflib raising must not kill the sender
            self.errors += 1
            if self.errors <= 3:
                self.news.append(f"cflib call failed: {type(e).__name__}: {str(e)[:40]}")
            return False

    def service(self):
        """One round of the worker: reconnect if due, the newest pose, the queued commands in
        order (kept while there is no link), the newest setpoint. On the worker thread (or
        inline when not threaded)."""
        if not self.connected:
            self._reconnect()
        with self._cv:
            commands = []
            if self.connected:
                commands, self._commands = list(self._commands), collections.deque()
            setpoint, self._setpoint = self._setpoint, None
            pose, self._pose = self._pose, None
        cf = self.cf
        # The pose first: an estimator without a recent one may refuse the arming request.
        if pose is not None and self.connected and not self.estop_sent and \
                self._call(cf.extpos.send_extpose, *pose):
            self.extposes += 1
        for c in commands:
            if c == "estop":
                if self._call(cf.supervisor.send_emergency_stop):
                    self.estop_sent += 1
            elif c == "arm":
                # The zero setpoint releases the firmware's thrust lock.
                self.arm_ack = None
                self._call(cf.supervisor.send_arming_request, True)
                self._send(0.0, 0.0, 0.0, 0)
            elif c == "disarm":
                self.arm_ack = None
                self._send(0.0, 0.0, 0.0, 0)
                self._call(cf.supervisor.send_arming_request, False)
        if self.estop_sent or not self.connected:
            return
        if setpoint is not None:
            args, arrival = setpoint
            self._send(*args, arrival=arrival)

    def _send(self, roll, pitch, yaw, units, arrival=None):
        """One send_setpoint, timed (cost, latency from ``arrival``, interval)."""
        t0 = time.perf_counter()
        ok = self._call(self.cf.commander.send_setpoint, roll, pitch, yaw, units)
        t1 = time.perf_counter()
        if not ok:
            return
        now = time.monotonic()
        self.sent += 1
        self.send_cost.append(t1 - t0)
        if arrival is not None and arrival != self._last_arrival:
            self._last_arrival = arrival
            self.latency.append(now - arrival)
        if self._last_send is not None and now - self._last_send < FIRMWARE_LEVEL_S:
            self.intervals.append(now - self._last_send)
        self._last_send = now

    def close(self):
        """Let the worker send what is queued, join it, then close cflib's link (which sends
        a zero setpoint)."""
        self._closing = True                   # no reconnect attempt from here on
        with self._cv:
            self._stop = True
            self._cv.notify()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        elif not self.threaded:
            self.service()
        self.connected = False
        self._close_cf()

    def summary(self):
        """The link's numbers for crazyflie_bridge.json (seconds, counts)."""
        cost, lat = _percentiles(self.send_cost), _percentiles(self.latency)
        iv = self.intervals
        return dict(uri=self.uri, connects=self.connects, drops=self.drops,
                    setpoints_sent=self.sent,
                    send_rate_hz=len(iv) / sum(iv) if len(iv) and sum(iv) > 0 else None,
                    send_cost_p50_s=cost[0], send_cost_p99_s=cost[1],
                    command_latency_p50_s=lat[0], command_latency_p99_s=lat[1],
                    extposes_forwarded=self.extposes,
                    telemetry_rejected=self.telemetry_rejected,
                    emergency_stops_sent=self.estop_sent, cflib_errors=self.errors)
