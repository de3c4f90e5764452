"""CRTP, the Crazyflie's packet protocol, as its UDP link carries it: the codec that
hwsim's Crazyflie firmware (``hwsim/crazyflie_firmware.py``) and the Crazyflie bridge share.

One UDP datagram is one CRTP packet (cflib ``crtp/udpdriver.py``): byte 0 is the header,
``port << 4 | 0b11 << 2 | channel`` (cflib ``crtp/crtpstack.py``; the two middle bits are
kept set for the bootloader and ignored on receipt), then 0 to 30 data bytes. There is no
checksum or framing: anything the network hands over must be checked field by field, so
every decoder here returns None for a malformed packet and never raises.

Multi-byte fields are little-endian. What lives where (firmware ``src/modules/src``):

- port 3 ch 0, the rpyt commander (``crtp_commander_rpyt.c``): ``<fffH`` roll, pitch,
  yaw (deg or deg/s), thrust (units); cflib's ``send_setpoint`` puts ``-pitch`` on the wire;
- port 5, log (``log.c``) and port 2, param (``param_logic.c``): tables of contents
  (``Toc``) fetched item by item, a CRC naming each table so a client can cache it;
- port 6, localization (``crtp_localization_service.c``): ch 0 ``<fff`` position, ch 1
  typed packets, type 8 ``<Bfffffff`` the external pose x, y, z (m), qx, qy, qz, qw;
- port 9, supervisor (``crtp_supervisor.c``): ch 1 commands, ch 0 state queries, answers
  with the command's high bit set;
- port 13, platform (``platformservice.c``), port 15, link (``crtpservice.c``).

Besides the codec, the two table services every CRTP device runs, as the firmware keeps
them: ``LogBlocks`` (log.c's blocks, their periods, LOG_DATA packing) and ``ParamTable``
(param_logic.c's reads, writes and set-by-name), so a device model keeps only its own
behaviour.
"""

import math
import struct
import zlib
from typing import NamedTuple

import numpy as np

# Ports (cflib CRTPPort; firmware crtp.h).
CONSOLE = 0
PARAM = 2
COMMANDER = 3
MEMORY = 4
LOG = 5
LOCALIZATION = 6
GENERIC_COMMANDER = 7
HIGH_LEVEL = 8
SUPERVISOR = 9
PLATFORM = 13
LINK = 15
# Largest data part of one packet, bytes (firmware CRTP_MAX_DATA_SIZE).
MAX_DATA = 30
# The null packet (port 15, channel 3, no data): cflib's UDP scan probes with it.
NULL_PACKET = b"\xff"
# CRTP protocol version this codec speaks (firmware crtp.h CRTP_PROTOCOL_VERSION): 12 is
# the first with the supervisor port, which cflib 0.1.34 uses for arming from 12 on.
PROTOCOL_VERSION = 12

# Channels and commands, by port.
TOC_CH = 0                    # log and param: the table of contents
TOC_ITEM, TOC_INFO = 2, 3     # ... its v2 commands (v1's 0 and 1 are gone from the firmware)
LOG_CONTROL_CH, LOG_DATA_CH = 1, 2
(LOG_DELETE, LOG_START, LOG_STOP, LOG_RESET, LOG_CREATE, LOG_APPEND,
 LOG_START_V2) = 2, 3, 4, 5, 6, 7, 8
# Largest log block payload, bytes (4 of a LOG_DATA packet are block id and timestamp),
# blocks at once, and variables over all blocks (log.c).
LOG_MAX_LEN, LOG_MAX_BLOCKS, LOG_MAX_OPS = 26, 16, 128
PARAM_READ_CH, PARAM_WRITE_CH, PARAM_MISC_CH = 1, 2, 3
PARAM_SET_BY_NAME, PARAM_EXTENDED_V2, PARAM_DEFAULT_V2 = 0, 7, 8
MEM_INFO_CH, MEM_INFO_COUNT = 0, 1
LOC_POSITION_CH, LOC_GENERIC_CH = 0, 1
LOC_ESTOP, LOC_ESTOP_WATCHDOG, LOC_EXT_POSE = 3, 4, 8
SUPERVISOR_INFO_CH, SUPERVISOR_COMMAND_CH = 0, 1
ARM, RECOVER, ESTOP, ESTOP_WATCHDOG = 1, 2, 3, 4
STATE_BITFIELD = 0x0C         # info query: the whole bitfield; 1..11 ask one bit each
RESPONSE = 0x80
PLATFORM_COMMAND_CH, PLATFORM_VERSION_CH = 0, 1
PLATFORM_ARM = 1              # deprecated arming on the platform port (platformservice.c)
LINK_ECHO, LINK_SOURCE = 0, 1
GENERIC_SETPOINT_CH, GENERIC_STOP = 0, 0

# errno values the firmware answers with (newlib's, as cflib decodes them).
ENOENT, ENOEXEC, ENOMEM, EACCES, EEXIST, EINVAL, E2BIG = 2, 8, 12, 13, 17, 22, 7

# Log variable types: id -> struct format (log.h; cflib LogTocElement.types).
LOG_TYPES = {1: "<B", 2: "<H", 3: "<I", 4: "<b", 5: "<h", 6: "<i", 7: "<f", 8: "<e"}
LOG_UINT8, LOG_UINT16, LOG_FLOAT = 1, 2, 7
# Param types: id -> struct format (param.h; cflib ParamTocElement.types), and the flags
# of a param TOC entry: read-only, "core" (a stable API), extended (persistent storage).
PARAM_TYPES = {0x08: "<B", 0x09: "<H", 0x0A: "<I", 0x00: "<b", 0x01: "<h", 0x02: "<i",
               0x06: "<f"}
PARAM_UINT8, PARAM_UINT16, PARAM_FLOAT = 0x08, 0x09, 0x06
PARAM_EXTENDED, PARAM_CORE, PARAM_RONLY = 0x10, 0x20, 0x40


def header(port, channel):
    """The header byte of a packet on ``port`` (0..15), ``channel`` (0..3)."""
    return (port & 0x0F) << 4 | 0b11 << 2 | (channel & 0x03)


def packet(port, channel, data=b""):
    """One datagram: the header and ``data`` (at most MAX_DATA bytes)."""
    return bytes((header(port, channel),)) + bytes(data)


def split(datagram):
    """(port, channel, data bytes) of one datagram, or None if it is not a CRTP packet
    (empty, or more than MAX_DATA data bytes)."""
    if not isinstance(datagram, (bytes, bytearray)) or not 1 <= len(datagram) <= MAX_DATA + 1:
        return None
    return datagram[0] >> 4, datagram[0] & 0x03, bytes(datagram[1:])


def _finite(values):
    return all(math.isfinite(v) for v in values)


class Setpoint(NamedTuple):
    """An rpyt setpoint as on the wire: roll (deg), pitch (deg, the firmware's legacy sign:
    cflib sends -pitch), yaw (deg, or deg/s in rate mode), thrust (units, 0..65535)."""

    roll: float
    pitch: float
    yaw: float
    thrust: int


def encode_setpoint(roll, pitch, yaw, thrust):
    """Port 3 ch 0 data of these wire fields (Setpoint's), as cflib's send_setpoint packs
    them after negating its pitch argument."""
    return struct.pack("<fffH", roll, pitch, yaw, thrust)


def decode_setpoint(data):
    """Setpoint of port 3 ch 0 data (exactly 14 bytes, every float finite), else None."""
    if len(data) != 14:
        return None
    sp = Setpoint(*struct.unpack("<fffH", data))
    return sp if _finite(sp[:3]) else None


def decode_generic_stop(data):
    """True if port 7 ch 0 data is the generic commander's stop setpoint (type 0: motors off,
    crtp_commander_generic.c), else None (another type is not for this firmware)."""
    return True if data == bytes((GENERIC_STOP,)) else None


class ExtPose(NamedTuple):
    """An external pose (the mocap's, to the estimator): position (m), unit quaternion."""

    x: float
    y: float
    z: float
    qx: float
    qy: float
    qz: float
    qw: float


# A position farther than this from the origin is not a lab's, m.
MAX_POSITION_M = 1000.0


def _position_ok(x, y, z):
    return _finite((x, y, z)) and math.sqrt(x * x + y * y + z * z) < MAX_POSITION_M


def decode_extpose(data):
    """ExtPose of port 6 ch 1 data of type 8 (29 bytes), or None unless finite, within
    MAX_POSITION_M of the origin and with a unit quaternion (within 1e-3)."""
    if len(data) != 29 or data[0] != LOC_EXT_POSE:
        return None
    pose = ExtPose(*struct.unpack("<7f", data[1:]))
    if not _finite(pose) or not _position_ok(*pose[:3]):
        return None
    if abs(math.sqrt(sum(q * q for q in pose[3:])) - 1.0) > 1e-3:
        return None
    return pose


def encode_extpose(x, y, z, qx, qy, qz, qw):
    """Port 6 ch 1 data of an external pose, as cflib's send_extpose packs it."""
    return struct.pack("<Bfffffff", LOC_EXT_POSE, x, y, z, qx, qy, qz, qw)


def decode_extpos(data):
    """(x, y, z) (m) of port 6 ch 0 position-only data (12 bytes), or None as decode_extpose."""
    if len(data) != 12:
        return None
    p = struct.unpack("<3f", data)
    return p if _position_ok(*p) else None


def decode_supervisor_command(data):
    """(command, argument) of port 9 ch 1 data: (ARM, True/False) for ``[1, arm]``, (RECOVER,
    None), (ESTOP, None) for ``[3]``, (ESTOP_WATCHDOG, None); None for anything else."""
    if len(data) == 2 and data[0] == ARM and data[1] in (0, 1):
        return ARM, bool(data[1])
    if len(data) == 1 and data[0] in (RECOVER, ESTOP, ESTOP_WATCHDOG):
        return data[0], None
    return None


def u16(data, at):
    """The uint16 at byte ``at`` of ``data``, or None if it is short."""
    return struct.unpack_from("<H", data, at)[0] if len(data) >= at + 2 else None


def pack_log_value(value, stored, fetched):
    """``value`` of a variable stored as log type ``stored``, packed as type ``fetched`` the
    way log.c's logRunBlock converts it (float -> int truncates toward zero, ints wrap to
    the fetched width, FP16 overflows to inf); None if ``fetched`` is not a log type."""
    if fetched not in LOG_TYPES:
        return None
    if stored == LOG_FLOAT:
        with np.errstate(over="ignore"):
            f = float(np.float32(value))
        i = int(f) if math.isfinite(f) and abs(f) < 2**31 else 0
    else:
        i = int(value)
        f = float(i)
    if fetched == LOG_FLOAT:
        return struct.pack("<f", f)
    if fetched == 8:
        with np.errstate(over="ignore"):
            return np.float16(f).tobytes()
    size = struct.calcsize(LOG_TYPES[fetched])
    return (i & (1 << 8 * size) - 1).to_bytes(size, "little")


def pack_param(type_id, value):
    """``value`` as param type ``type_id`` (wrapped to its width for ints); None if it is
    not a param type or a float is not finite."""
    fmt = PARAM_TYPES.get(type_id & 0x0F)
    if fmt is None:
        return None
    if fmt == "<f":
        return struct.pack(fmt, value) if math.isfinite(value) else None
    size = struct.calcsize(fmt)
    return (int(value) & (1 << 8 * size) - 1).to_bytes(size, "little")


def unpack_param(type_id, raw):
    """The value of param type ``type_id`` in ``raw`` (exactly its size), or None."""
    fmt = PARAM_TYPES.get(type_id & 0x0F)
    if fmt is None or len(raw) != struct.calcsize(fmt):
        return None
    v = struct.unpack(fmt, raw)[0]
    return v if fmt != "<f" or math.isfinite(v) else None


class TocEntry(NamedTuple):
    """One log variable or parameter: group and name (text), type id (LOG_TYPES or
    PARAM_TYPES, with the PARAM_* flags for a param)."""

    group: str
    name: str
    type: int


class Toc:
    """A table of contents as the firmware serves it: entries by id (their order), and a
    CRC of the whole table, chained entry by entry like log.c / param_logic.c's, so a client
    caching tables by CRC (cflib's TocCache) never takes an old table for this one."""

    def __init__(self, entries, kind):
        self.entries = list(entries)
        self.ids = {f"{e.group}.{e.name}": i for i, e in enumerate(self.entries)}
        crc = 0
        # ``kind`` ("log" or "param") starts the chain: cflib keys its cache on the CRC
        # alone, so a log and a param table must never share one.
        for e in [TocEntry(kind, "", 0)] + self.entries:
            if len(e.group) + len(e.name) + 2 > LOG_MAX_LEN:
                raise ValueError(f"{e.group}.{e.name}: name too long for one TOC item")
            crc = zlib.crc32(struct.pack("<IB", crc, e.type) + (e.group + "." + e.name).encode())
        self.crc = crc

    def __len__(self):
        return len(self.entries)

    def info(self, extra=b""):
        """Data of the v2 info answer: the command, entry count (u16), CRC (u32), ``extra``."""
        return struct.pack("<BHI", TOC_INFO, len(self.entries), self.crc) + extra

    def item(self, ident):
        """Data of the v2 item answer for entry ``ident``: command, id (u16), type, group
        and name each NUL-terminated; only the command if there is no such entry."""
        if not 0 <= ident < len(self.entries):
            return bytes((TOC_ITEM,))
        e = self.entries[ident]
        return struct.pack("<BHB", TOC_ITEM, ident, e.type) + \
            e.group.encode() + b"\0" + e.name.encode() + b"\0"

    def answer(self, data, extra=b""):
        """("info" or "items", answer data) for a TOC-channel request's data (info with
        ``extra`` appended), or None if it is not a v2 TOC request."""
        if data == bytes((TOC_INFO,)):
            return "info", self.info(extra)
        if len(data) == 3 and data[0] == TOC_ITEM:
            return "items", self.item(u16(data, 1))
        return None


def _type_size(t):
    return struct.calcsize(LOG_TYPES[t])


class LogBlock:
    """One log block: its variables [(toc id, fetched type)], period (s; 0: once, None:
    stopped) and when it is next due (s, the server's clock)."""

    def __init__(self):
        self.ops, self.period, self.next_at = [], None, 0.0


class LogBlocks:
    """The log service's blocks as log.c keeps them, for a device serving ``toc``."""

    # Bytes a control command needs (log.c reads past a short packet; this refuses it).
    _NEED = {LOG_RESET: 1, LOG_DELETE: 2, LOG_STOP: 2, LOG_START: 3, LOG_START_V2: 4,
             LOG_CREATE: 2, LOG_APPEND: 2}

    def __init__(self, toc):
        self.toc, self.blocks = toc, {}

    def control(self, data, now):
        """Act at ``now`` (s) on control-channel data; the answer ``[cmd, block, errno]``
        (ENOEXEC: an unknown command), or None if the packet is malformed. A start
        with period 0 makes the block due once at once (logStartBlock)."""
        if not data:
            return None
        cmd, bid = data[0], data[1] if len(data) > 1 else 0
        if len(data) < self._NEED.get(cmd, 1) or (
                cmd in (LOG_CREATE, LOG_APPEND) and (len(data) - 2) % 3):
            return None
        block, ret = self.blocks.get(bid), 0
        if cmd in (LOG_CREATE, LOG_APPEND):
            ret = self._add(cmd == LOG_CREATE, bid, data[2:])
        elif cmd == LOG_RESET:
            self.blocks.clear()
        elif cmd not in (LOG_DELETE, LOG_STOP, LOG_START, LOG_START_V2):
            ret = ENOEXEC
        elif block is None:
            ret = ENOENT
        elif cmd == LOG_DELETE:
            del self.blocks[bid]
        elif cmd == LOG_STOP:
            block.period = None
        else:
            ms = data[2] * 10 if cmd == LOG_START else u16(data, 2)
            block.period, block.next_at = ms / 1000.0, now + ms / 1000.0
        return bytes((cmd, bid, ret))

    def size(self, block):
        """Bytes of a block's values in one LOG_DATA packet."""
        return sum(_type_size(f) for _, f in block.ops)

    def _add(self, create, bid, ops):
        """Create or append to block ``bid`` the ops (type byte, u16 id each); an errno."""
        if create:
            if bid in self.blocks:
                return EEXIST
            if len(self.blocks) >= LOG_MAX_BLOCKS:
                return ENOMEM
            self.blocks[bid] = LogBlock()
        block = self.blocks.get(bid)
        if block is None:
            return ENOENT
        for k in range(0, len(ops), 3):
            fetched, ident = ops[k] & 0x0F, u16(ops, k + 1)
            if fetched not in LOG_TYPES:
                return EINVAL
            if self.size(block) + _type_size(fetched) > LOG_MAX_LEN:
                return E2BIG
            if sum(len(b.ops) for b in self.blocks.values()) >= LOG_MAX_OPS:
                return ENOMEM
            if ident >= len(self.toc):           # 0xFFFF (raw memory) is not served
                return ENOENT
            block.ops.append((ident, fetched))
        return 0

    def due(self, now):
        """[(block id, ops)] of the blocks due at ``now`` (s); their timers move on."""
        out = []
        for bid, block in self.blocks.items():
            # A tolerance of 1 us, so float sums of periods never slip a packet a tick.
            if block.period is not None and now >= block.next_at - 1e-6:
                out.append((bid, block.ops))
                if block.period == 0:
                    block.period = None
                    continue
                block.next_at += block.period
                if block.next_at <= now:         # late (a stalled server): no burst
                    block.next_at = now + block.period
        return out

    def data(self, bid, ops, values, stamp_ms):
        """LOG_DATA data of block ``bid``: id, 3-byte timestamp (ms), each op's value
        (``values[toc id]`` in the stored type) packed as fetched."""
        return bytes((bid,)) + (stamp_ms & 0xFFFFFF).to_bytes(3, "little") + b"".join(
            pack_log_value(values[i], self.toc.entries[i].type, f) for i, f in ops)


class ParamTable:
    """The param service's values as param_logic.c keeps them, for a device serving ``toc``
    with ``defaults`` ({"group.name": value})."""

    def __init__(self, toc, defaults):
        self.toc, self.defaults, self.values = toc, dict(defaults), dict(defaults)

    def request(self, ch, data):
        """(kind, answer data or None, (name, value) written or None) for a read (ch 1),
        write (ch 2) or misc (ch 3) request; kind "reads", "writes", "misc", "malformed"
        or "unknown". A read-only parameter's write gets no answer (param_logic.c)."""
        if ch == PARAM_MISC_CH:
            return self._misc(data)
        if ch not in (PARAM_READ_CH, PARAM_WRITE_CH):
            return "unknown", None, None
        ident = u16(data, 0)
        if ident is None or (ch == PARAM_READ_CH and len(data) != 2):
            return "malformed", None, None
        if ident >= len(self.toc):
            return "unknown", data[:2] + bytes((ENOENT,)), None
        e = self.toc.entries[ident]
        name = f"{e.group}.{e.name}"
        if ch == PARAM_READ_CH:
            return "reads", data + b"\0" + pack_param(e.type, self.values[name]), None
        value = unpack_param(e.type, data[2:])
        if value is None:
            return "malformed", None, None
        if e.type & PARAM_RONLY:
            return "writes", None, None
        return "writes", data, (name, value)

    def _misc(self, data):
        if data[:1] == bytes((PARAM_SET_BY_NAME,)):
            parts = data[1:].split(b"\0", 2)        # group, name, type and value
            if len(parts) < 3 or not parts[2]:
                return "malformed", None, None
            name = (parts[0] + b"." + parts[1]).decode("latin-1")
            ident = self.toc.ids.get(name)
            e = self.toc.entries[ident] if ident is not None else None
            value = unpack_param(parts[2][0], parts[2][1:])
            flags = PARAM_CORE | PARAM_RONLY | PARAM_EXTENDED
            err = (ENOENT if e is None else EINVAL if parts[2][0] != e.type & ~flags or
                   value is None else EACCES if e.type & PARAM_RONLY else 0)
            answer = data[:len(parts[0]) + len(parts[1]) + 3] + bytes((err,))
            return "writes", answer, None if err else (name, value)
        ident = u16(data, 1)
        if len(data) != 3 or data[0] not in (PARAM_EXTENDED_V2, PARAM_DEFAULT_V2):
            return "unknown", None, None
        if data[0] == PARAM_DEFAULT_V2 and ident < len(self.toc):
            e = self.toc.entries[ident]
            value = self.defaults[f"{e.group}.{e.name}"]
            return "misc", data + b"\0" + pack_param(e.type, value), None
        return "misc", data + bytes((ENOENT,)), None     # no parameter has an extended type
