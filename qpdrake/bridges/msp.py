"""MultiWii Serial Protocol v1 (MSP), as the PlutoX drone speaks it over TCP.

A frame on the wire::

    '$' 'M' <dir> <size> <cmd> <payload: size bytes> <checksum>

- ``dir`` is ``'<'`` for a frame to the drone, ``'>'`` for its reply and ``'!'``
  for an error reply (the drone does not know or refuses the command);
- ``size`` (u8) is the payload length, so a frame is 6 to 6 + 255 bytes;
- ``cmd`` (u8) is the command number (``MSP_*`` below);
- ``checksum`` (u8) is the XOR of ``size``, ``cmd`` and every payload byte. The
  three header bytes are not covered, so a frame whose direction byte is changed
  from ``'<'`` to ``'>'`` still verifies: the parser cannot tell, and says so by
  reporting the direction it read.

Multi-byte payload fields are little-endian. Requests for telemetry
(``MSP_ATTITUDE``, ``MSP_ANALOG``) carry an empty payload; the drone replies with a
``'>'`` frame of the same command number.

Sticks (``MSP_SET_RAW_RC``) are eight uint16 channels in the order of
``RC_CHANNELS``, 1000-2000 us. The firmware treats a value outside 885-2115 on
any of the first four as receiver loss (its failsafe), so ``set_raw_rc`` refuses
anything outside a safe window rather than clamping it: a bridge that computed
an out-of-range stick has a bug, and a clamped value would hide it. AUX4 in
1300-2100 arms (``AUX_ARM`` 1500, ``AUX_DISARM`` 1200); AUX3 in 1300-2100 turns
the firmware's altitude hold on (``AUX_ALT_HOLD_OFF`` 1000 gives direct throttle).

``MspParser`` turns a TCP byte stream, cut anywhere, back into frames. TCP does
not keep message boundaries, and a bridge may connect mid-frame, so the parser
resynchronises on the next ``'$'`` and never believes a frame whose checksum
fails.
"""

import operator
import struct
from dataclasses import dataclass
from functools import reduce

MSP_ATTITUDE = 108
MSP_ANALOG = 110
MSP_SET_RAW_RC = 200
MSP_SET_COMMAND = 217

# MSP_SET_COMMAND codes.
CMD_TAKE_OFF = 1
CMD_LAND = 2

TO_DRONE = "<"
FROM_DRONE = ">"
ERROR = "!"
DIRECTIONS = (TO_DRONE, FROM_DRONE, ERROR)

PREAMBLE = b"$M"
HEADER_LEN = 5  # '$' 'M' dir size cmd
MAX_PAYLOAD = 255
MAX_FRAME = HEADER_LEN + MAX_PAYLOAD + 1

RC_CHANNELS = ("ROLL", "PITCH", "THROTTLE", "YAW", "AUX1", "AUX2", "AUX3", "AUX4")
RC_LO = 1000
RC_HI = 2000
# Outside this window on ROLL..YAW the firmware declares receiver loss.
RC_FAILSAFE_LO = 885
RC_FAILSAFE_HI = 2115
AUX_ARM = 1500
AUX_DISARM = 1200
# An AUX channel in this window switches its function on (AUX4: armed; AUX3: altitude hold).
AUX_ON_LO, AUX_ON_HI = 1300, 2100
AUX_ALT_HOLD_OFF = 1000

_DIRECTION_BYTES = frozenset(d.encode("ascii")[0] for d in DIRECTIONS)
_DOLLAR = PREAMBLE[0]
_M = PREAMBLE[1]
_ATTITUDE = struct.Struct("<hhh")
_ANALOG = struct.Struct("<BHHH")


def checksum(size, cmd, payload):
    """The MSP v1 checksum: XOR of size, cmd and every payload byte."""
    return reduce(operator.xor, payload, size ^ cmd)


def encode(cmd, payload=b"", direction=TO_DRONE):
    """One MSP v1 frame: ``$M``, direction, size, cmd, payload, checksum."""
    if isinstance(cmd, bool) or not isinstance(cmd, int) or not 0 <= cmd <= 255:
        raise ValueError(f"MSP command must be an integer in 0..255, got {cmd!r}")
    payload = bytes(payload)
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"MSP v1 payload is at most {MAX_PAYLOAD} bytes, got {len(payload)}")
    if direction not in DIRECTIONS:
        raise ValueError(f"MSP direction must be one of {DIRECTIONS}, got {direction!r}")
    size = len(payload)
    return (PREAMBLE + direction.encode("ascii") + bytes((size, cmd)) + payload
            + bytes((checksum(size, cmd, payload),)))


def request(cmd):
    """A telemetry request: command ``cmd`` to the drone with an empty payload."""
    return encode(cmd)


def set_raw_rc(channels, lo=RC_LO, hi=RC_HI):
    """MSP_SET_RAW_RC for eight channels (ROLL, PITCH, THROTTLE, YAW, AUX1-4), each in [lo, hi].

    Raises ValueError naming the channel index, its name and its value when one is
    not an integer in [lo, hi]; nothing is clamped, because a stick the bridge
    should not have computed must stop it, not fly. Widening [lo, hi] beyond
    885-2115 lets a stick through that the firmware reads as receiver loss.
    """
    lo, hi = operator.index(lo), operator.index(hi)
    if not 0 <= lo <= hi <= 0xFFFF:
        raise ValueError(f"set_raw_rc: need 0 <= lo <= hi <= 65535, got lo={lo}, hi={hi}")
    channels = list(channels)
    if len(channels) != len(RC_CHANNELS):
        raise ValueError(f"set_raw_rc: need {len(RC_CHANNELS)} channels "
                         f"{RC_CHANNELS}, got {len(channels)}")
    values = []
    for i, value in enumerate(channels):
        # operator.index takes numpy integers but refuses floats, whose rounding
        # would be a silent decision about what the pilot meant.
        try:
            v = None if isinstance(value, bool) else operator.index(value)
        except TypeError:
            v = None
        if v is None or not lo <= v <= hi:
            raise ValueError(f"set_raw_rc: channel {i} ({RC_CHANNELS[i]}) = {value!r} "
                             f"is outside [{lo}, {hi}]")
        values.append(v)
    return encode(MSP_SET_RAW_RC, struct.pack("<8H", *values))


def set_command(code):
    """MSP_SET_COMMAND with a uint16 ``code`` (CMD_TAKE_OFF, CMD_LAND)."""
    try:
        c = None if isinstance(code, bool) else operator.index(code)
    except TypeError:
        c = None
    if c is None or not 0 <= c <= 0xFFFF:
        raise ValueError(f"set_command: code must be an integer in 0..65535, got {code!r}")
    return encode(MSP_SET_COMMAND, struct.pack("<H", c))


def decode_attitude(payload):
    """MSP_ATTITUDE reply -> (roll_deg, pitch_deg, heading_deg), or None if not 6 bytes."""
    if len(payload) != _ATTITUDE.size:
        return None
    angx, angy, heading = _ATTITUDE.unpack(bytes(payload))
    # The firmware sends roll and pitch in tenths of a degree, heading in whole degrees.
    return angx / 10.0, angy / 10.0, float(heading)


def decode_analog(payload):
    """MSP_ANALOG reply -> (vbat_volts, powermeter_sum, rssi, amperage), or None if not 7 bytes.

    Only vbat is scaled (0.1 V units); the others are returned as the raw
    integers the firmware sends.
    """
    if len(payload) != _ANALOG.size:
        return None
    vbat, power, rssi, amperage = _ANALOG.unpack(bytes(payload))
    return vbat / 10.0, power, rssi, amperage


@dataclass(frozen=True)
class Frame:
    """One verified MSP frame: direction ('<', '>' or '!'), command number and payload."""

    direction: str
    cmd: int
    payload: bytes

    def encode(self):
        """The frame's bytes on the wire."""
        return encode(self.cmd, self.payload, self.direction)


class MspParser:
    """Incremental MSP v1 decoder for a byte stream cut anywhere.

    Counters: ``frames`` accepted; ``bad_checksum`` headers whose checksum failed;
    ``garbage_bytes`` bytes discarded outside any accepted frame. Every byte fed is
    in exactly one of: an accepted frame, ``garbage_bytes``, or ``pending``.
    """

    def __init__(self):
        """An empty parser with zeroed counters."""
        self._buf = bytearray()
        self.frames = 0
        self.bad_checksum = 0
        self.garbage_bytes = 0

    @property
    def pending(self):
        """Bytes held back as the possible start of a frame (always < MAX_FRAME)."""
        return len(self._buf)

    def feed(self, data):
        """Append ``data`` (any bytes-like) and return the frames it completes, in order."""
        out = []
        data = memoryview(data).cast("B")
        # Appending at most one frame's worth at a time keeps the buffer under
        # 2 * MAX_FRAME even when a caller hands over megabytes of garbage at once.
        for start in range(0, len(data), MAX_FRAME):
            self._buf += data[start:start + MAX_FRAME]
            self._drain(out)
        return out

    def reset(self):
        """Drop any partial frame (after a reconnect, say); the counters are kept."""
        self.garbage_bytes += len(self._buf)
        self._buf.clear()

    def _drain(self, out):
        """Take every complete frame off the front of the buffer, discarding garbage."""
        buf = self._buf
        n = len(buf)
        pos = 0
        while pos < n:
            start = buf.find(_DOLLAR, pos)
            if start < 0:
                self.garbage_bytes += n - pos
                pos = n
                break
            self.garbage_bytes += start - pos
            pos = start
            avail = n - pos
            # A header that is wrong so far costs only its '$': the bytes after it
            # are scanned again, since a real frame may start inside a false one.
            if avail < 2:
                break
            if buf[pos + 1] != _M:
                self.garbage_bytes += 1
                pos += 1
                continue
            if avail < 3:
                break
            if buf[pos + 2] not in _DIRECTION_BYTES:
                self.garbage_bytes += 1
                pos += 1
                continue
            if avail < 4:
                break
            size = buf[pos + 3]
            length = HEADER_LEN + size + 1
            if avail < length:
                break
            cmd = buf[pos + 4]
            payload = bytes(buf[pos + HEADER_LEN:pos + HEADER_LEN + size])
            if checksum(size, cmd, payload) != buf[pos + length - 1]:
                # A corrupted size makes a false frame that may swallow the next
                # real one; rescanning from the byte after '$' recovers it.
                self.bad_checksum += 1
                self.garbage_bytes += 1
                pos += 1
                continue
            out.append(Frame(chr(buf[pos + 2]), cmd, payload))
            self.frames += 1
            pos += length
        del buf[:pos]
