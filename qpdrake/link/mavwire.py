"""The wire: signed MAVLink 2 over UDP, one datagram per frame, checked before it is believed.

Every process on the link (ground station, drones or their bridges, mocap,
``qpdrake hwsim``) talks through a ``MavEndpoint``. pymavlink packs and signs what
we send and decodes payloads; the endpoint itself decides what is believed, in
this order, and counts every rejection under its own name:

1. ``foreign_address``: the datagram's source is not a configured peer;
2. ``malformed``: not exactly whole MAVLink 2 frames, a bad length, CRC or payload;
3. ``unsigned`` / ``bad_signature``: signing is on and the frame carries no
   signature, or one that does not verify with our key (MAVLink 1 is unsigned);
4. ``replayed``: the signature's timestamp was already seen on that (link id,
   system, component) stream, or is older than the stream's newest by more than
   ``replay_window_s``, or a new stream is more than a minute behind our clock;
5. ``spoofed_source``: the frame's system id is not one the peer address may use.

The replay window departs from MAVLink 2's letter on purpose: its rule (strictly
increasing timestamps) drops every datagram that a jittery link delivers out of
order, which at 50 ms of jitter on a 100 Hz mocap stream is about a third of them
(measured with hwsim). As IPsec's anti-replay window does, we accept a late
timestamp once, within the window; an exact replay is still refused, and
``replay_window_s: 0`` restores the strict rule.

Why not pymavlink's own signature check: it records a stream's timestamp *before*
it verifies the signature, so one forged frame with a timestamp far in the future
would make every genuine frame after it look replayed (a denial of service by anyone
on the network). Here the timestamp is recorded only for frames that verify.

Frames: MAVLink's NED world and FRD body frames. qpdrake's world is z-up and its
body frames FLU; ``to_ned`` / ``from_ned`` convert (a half turn about x, the same
for world and body, so positions map by C = diag(1, -1, -1) and rotations by C R C).
"""

import hashlib
import ipaddress
import os
import socket
import stat
import struct
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RotationMatrix
from pymavlink.dialects.v20 import common as mavlink

from .settings import LinkConfigError, parse_address   # the wire's config errors, pure

# Seconds between the Unix epoch and the MAVLink signing epoch (2015-01-01 00:00:00 UTC).
_SIGNING_EPOCH = 1420070400
_V2_MAGIC = 0xFD
_HEADER_LEN = 10
_CRC_LEN = 2
_SIG_LEN = 13
# The MAVLink 2 rule: a new stream may be at most one minute behind our clock (10 us units).
_NEW_STREAM_WINDOW = 60 * 100_000
_C = np.diag([1.0, -1.0, -1.0])

REJECTIONS = ("foreign_address", "malformed", "unsigned", "bad_signature", "replayed",
              "spoofed_source", "invalid_content")

# What each endpoint's socket may hold unread, bytes. Linux's default (rmem_default, 208 KB)
# holds only ~256 small datagrams: 0.6 s of a 2-quad link's ~400 a second. A sender that
# stalls and then catches up (hwsim does, on its frame grid) delivers its backlog in one
# burst, and whatever exceeds the buffer between two reads is dropped by our own socket,
# which the ground then counted as frames lost on the link (tests/test_link_wire.py, the
# burst test). 8 MB holds ~10 000, seconds of the largest link. Without the privilege to
# exceed net.core.rmem_max the OS gives less; ``receive_buffer_bytes`` says what it gave.
RECEIVE_BUFFER_BYTES = 8 << 20
# Linux's socket options: a buffer above rmem_max (needs CAP_NET_ADMIN), and the running
# count of datagrams the socket dropped for want of room, delivered with each datagram.
_SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
_SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)


def signing_timestamp(unix_time=None):
    """The MAVLink signing clock: 10 us units since 2015-01-01 UTC."""
    return int(((time.time() if unix_time is None else unix_time) - _SIGNING_EPOCH) * 100_000)


def load_key(path, where="link.key_file"):
    """The 32-byte signing key in ``path`` (64 hex digits, or 32 raw bytes).

    Raises LinkConfigError naming ``where`` and the path when the file is missing,
    unreadable or not a key; a key readable by other users is refused too, as
    ssh refuses a private key, because it lets anyone on the machine fly the drones.
    """
    if not path:
        raise LinkConfigError(f"{where}: signing is on but no key file is named "
                              "(create one with `qpdrake keygen FILE`)")
    try:
        info = os.stat(path)
        with open(path, "rb") as f:
            data = f.read(200)
    except OSError as e:
        raise LinkConfigError(f"{where}: cannot read key file {path!r}: {e.strerror}") from None
    if info.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise LinkConfigError(f"{where}: key file {path!r} is readable by other users "
                              f"(mode {stat.S_IMODE(info.st_mode):o}); chmod 600 it")
    text = data.strip()
    try:
        if len(text) == 64:
            return bytes.fromhex(text.decode("ascii"))
    except (ValueError, UnicodeDecodeError):
        pass
    if len(data) == 32:
        return data
    raise LinkConfigError(f"{where}: {path!r} is not a key: expected 64 hex digits or 32 bytes")


def write_key(path):
    """Create a new random key file at ``path`` (mode 600); refuses to overwrite one."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(os.urandom(32).hex() + "\n")
    return path




def check_bind_address(address, allow_network, where):
    """Refuse to listen beyond loopback unless the scenario allows it explicitly."""
    if not allow_network and not ipaddress.ip_address(address[0]).is_loopback:
        raise LinkConfigError(f"{where}: {address[0]} is not loopback; set "
                              "hardware.allow_network: true to listen on a real network")


def bind_socket(kind, address, allow_network, where):
    """A socket of ``kind`` (socket.SOCK_DGRAM or SOCK_STREAM) bound to ``address``, loopback
    unless the network is allowed; LinkConfigError naming ``where`` if it cannot listen."""
    check_bind_address(address, allow_network, where)
    sock = socket.socket(socket.AF_INET, kind)
    if kind == socket.SOCK_STREAM:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)   # restart at once
    try:
        sock.bind(address)
    except OSError as e:
        sock.close()
        raise LinkConfigError(f"{where}: cannot listen on {address[0]}:{address[1]}: "
                              f"{e.strerror}") from None
    return sock


def _size_receive_buffer(sock, want):
    """Ask for a ``want``-byte receive buffer (past rmem_max where permitted); returns the
    size the OS gave, bytes (Linux reports twice what is asked: its bookkeeping's share)."""
    if want:
        for option in (_SO_RCVBUFFORCE, socket.SO_RCVBUF):
            try:
                sock.setsockopt(socket.SOL_SOCKET, option, want)
                break
            except OSError:           # not permitted (or not Linux): the next option
                continue
    return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)


# --- frames ---------------------------------------------------------------------


def to_ned(p, R):
    """Position and rotation of a z-up/FLU body in MAVLink's NED/FRD convention."""
    return _C @ p, _C @ R @ _C


from_ned = to_ned   # the conversion is its own inverse


def quat_wxyz(R):
    """Unit quaternion [w, x, y, z] of a rotation matrix (w >= 0)."""
    q = RotationMatrix.ProjectToRotationMatrix(np.asarray(R, float)).ToQuaternion().wxyz()
    return q if q[0] >= 0 else -q


def rotation_wxyz(q):
    """Rotation matrix of a quaternion [w, x, y, z] (normalised first)."""
    q = np.asarray(q, float)
    return RotationMatrix(Quaternion(q / np.linalg.norm(q))).matrix()


# --- the endpoint ------------------------------------------------------------------


@dataclass
class Received:
    """One accepted frame: the decoded message, where it came from, when it arrived."""

    msg: object            # a pymavlink MAVLink_message
    address: tuple         # (host, port) of the sender
    arrival: float         # time.monotonic() at reception, s


@dataclass
class LinkCounters:
    """Per-endpoint counts: datagrams in and out, frames accepted, and each rejection."""

    received: int = 0
    sent: int = 0
    accepted: int = 0
    rejected: dict = field(default_factory=lambda: dict.fromkeys(REJECTIONS, 0))
    # Datagrams our own socket dropped because its receive buffer was full (Linux reports
    # them; elsewhere 0): lost here, not on the link.
    dropped_at_socket: int = 0

    def total_rejected(self):
        return sum(self.rejected.values())


class MavEndpoint:
    """A UDP socket speaking signed MAVLink 2 (see the module docstring).

    ``peers`` maps each allowed source address (host, port) to the set of system ids
    it may send as. ``key`` (32 bytes) signs what we send and is required of what we
    accept when ``signing`` is on. The socket is non-blocking: ``poll`` returns what
    has arrived and never waits.
    """

    def __init__(self, bind, peers, system_id, component_id=1, key=None, signing=True,
                 link_id=0, allow_network=False, where="link", replay_window_s=0.2,
                 receive_buffer_bytes=RECEIVE_BUFFER_BYTES):
        if signing and (key is None or len(key) != 32):
            raise LinkConfigError(f"{where}: signing is on and needs a 32-byte key")
        self.peers = {tuple(a): frozenset(ids) for a, ids in peers.items()}
        self.key, self.signing = key, signing
        self.counters = LinkCounters()
        self._streams = {}          # stream -> (newest timestamp, set of recent ones)
        self._window = int(replay_window_s * 100_000)
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        if signing:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = link_id
        self._decoder = mavlink.MAVLink(None)       # decodes only; never checks signatures
        self.sock = bind_socket(socket.SOCK_DGRAM, bind, allow_network, where)
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()
        self.receive_buffer_bytes = _size_receive_buffer(self.sock, receive_buffer_bytes)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, _SO_RXQ_OVFL, 1)
            self._ovfl_space = socket.CMSG_SPACE(4)
        except (OSError, AttributeError):
            self._ovfl_space = 0           # not Linux: no count of our own drops

    def close(self):
        self.sock.close()

    # --- sending -------------------------------------------------------------------

    def pack(self, msg):
        """The bytes of ``msg`` from this endpoint, signed when signing is on."""
        if self.signing:
            # pymavlink counts up from its last timestamp; keep it on the wall clock too.
            self.mav.signing.timestamp = max(self.mav.signing.timestamp, signing_timestamp())
        return msg.pack(self.mav)

    def send(self, msg, address):
        """Pack and send ``msg`` to ``address``; returns the bytes (or None if the OS refused)."""
        data = self.pack(msg)
        return data if self.send_bytes(data, address) else None

    def send_bytes(self, data, address):
        try:
            self.sock.sendto(data, address)
        except OSError:
            return False       # e.g. nobody listening yet on loopback: UDP may drop it
        self.counters.sent += 1
        return True

    # --- receiving -------------------------------------------------------------------

    def poll(self, max_datagrams=1000):
        """Every frame accepted from the datagrams waiting now (never blocks)."""
        out = []
        for data, address, arrival in self.recv_raw(max_datagrams):
            out.extend(self.accept(data, address, arrival))
        return out

    def recv_raw(self, max_datagrams=1000):
        """The datagrams waiting now, unchecked: (bytes, address, arrival time). Each carries
        the socket's running count of datagrams it had to drop; ``dropped_at_socket``
        follows it."""
        out = []
        for _ in range(max_datagrams):
            try:
                if self._ovfl_space:
                    data, ancillary, _, address = self.sock.recvmsg(2048, self._ovfl_space)
                    for level, kind, value in ancillary:
                        if level == socket.SOL_SOCKET and kind == _SO_RXQ_OVFL and \
                                len(value) >= 4:
                            self.counters.dropped_at_socket = struct.unpack("I", value[:4])[0]
                else:
                    data, address = self.sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue       # ICMP port-unreachable echoes on loopback; not data
            out.append((data, address, time.monotonic()))
        return out

    def accept(self, data, address, arrival):
        """The frames of one datagram that pass every check (module docstring), in order.

        A datagram with any bad frame is dropped whole: its sender is broken or
        hostile, and nothing it carries can be trusted."""
        self.counters.received += 1
        reject = self.counters.rejected
        allowed = self.peers.get(tuple(address[:2]))
        if allowed is None:
            reject["foreign_address"] += 1
            return []
        frames = _split_frames(data)
        if frames is None:
            reject["malformed"] += 1
            return []
        accepted, seen = [], []
        for frame in frames:
            signed = bool(frame[2] & mavlink.MAVLINK_IFLAG_SIGNED)
            if self.signing:
                why = self._check_signature(frame, signed, seen)
                if why:
                    reject[why] += 1
                    return []
                seen.append((_stream_key(frame), _signature_time(frame)))
            try:
                msg = self._decoder.decode(bytearray(frame))
            except Exception:       # pymavlink raises MAVError, struct.error, ...
                reject["malformed"] += 1
                return []
            if isinstance(msg, (mavlink.MAVLink_unknown, mavlink.MAVLink_bad_data)):
                reject["malformed"] += 1
                return []
            if msg.get_srcSystem() not in allowed:
                reject["spoofed_source"] += 1
                return []
            accepted.append(msg)
        for key, ts in seen:              # only now: every frame verified
            self._remember(key, ts)
        self.counters.accepted += len(accepted)
        return [Received(m, tuple(address[:2]), arrival) for m in accepted]

    def _check_signature(self, frame, signed, seen):
        """The rejection name for this frame's signature, or None if it verifies."""
        if not signed:
            return "unsigned"
        digest = hashlib.sha256(self.key + bytes(frame[:-6])).digest()[:6]
        if digest != bytes(frame[-6:]):
            return "bad_signature"
        ts = _signature_time(frame)
        key = _stream_key(frame)
        if (key, ts) in seen:
            return "replayed"
        stream = self._streams.get(key)
        if stream is None:
            if ts + _NEW_STREAM_WINDOW < signing_timestamp():
                return "replayed"
            return None
        newest, recent = stream
        if ts > newest:
            return None
        if ts <= newest - self._window or ts in recent:
            return "replayed"
        return None

    def _remember(self, key, ts):
        newest, recent = self._streams.get(key, (ts, set()))
        newest = max(newest, ts)
        recent.add(ts)
        if len(recent) > 64:                # forget what the window no longer admits
            recent = {t for t in recent if t > newest - self._window}
        self._streams[key] = (newest, recent)

    def reject_invalid(self):
        """Count a frame that decoded but whose values cannot be acted on (NaN, ...)."""
        self.counters.rejected["invalid_content"] += 1


def _split_frames(data):
    """The whole MAVLink 2 frames in ``data``, or None if it is anything else."""
    frames, i = [], 0
    while i < len(data):
        if len(data) - i < _HEADER_LEN + _CRC_LEN or data[i] != _V2_MAGIC:
            return None
        end = i + _HEADER_LEN + data[i + 1] + _CRC_LEN
        if data[i + 2] & mavlink.MAVLINK_IFLAG_SIGNED:
            end += _SIG_LEN
        if data[i + 2] & ~mavlink.MAVLINK_IFLAG_SIGNED or end > len(data):
            return None            # unknown incompatibility flags or truncated
        frames.append(data[i:end])
        i = end
    return frames or None


def _signature_time(frame):
    lo, hi = struct.unpack("<IH", bytes(frame[-12:-6]))
    return lo + (hi << 32)


def _stream_key(frame):
    # (link id, system id, component id)
    return frame[-13], frame[5], frame[6]
