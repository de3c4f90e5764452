"""MSP v1 for the PlutoX (bridges/msp.py): exact bytes, the parser on cut and corrupted streams, fuzzed.

The fuzz tests try QPDRAKE_FUZZ_EXAMPLES (10 000) cases each, derandomised so CI is
repeatable; QPDRAKE_FUZZ_RANDOM=1 draws fresh ones:

    QPDRAKE_FUZZ_EXAMPLES=200000 QPDRAKE_FUZZ_RANDOM=1 .venv/bin/python -m pytest tests/test_msp.py
"""

import os
import random
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from qpdrake.bridges import msp
from qpdrake.bridges.msp import Frame, MspParser

FUZZ = settings(max_examples=int(os.environ.get("QPDRAKE_FUZZ_EXAMPLES", "10000")),
                deadline=None, derandomize=not os.environ.get("QPDRAKE_FUZZ_RANDOM"),
                database=None, suppress_health_check=list(HealthCheck))

# From the design document: MSP_SET_RAW_RC, armed (AUX4 1500), throttle low, AUX3 1000
# (direct throttle). Decoded under ROLL, PITCH, THROTTLE, YAW, AUX1..AUX4 the bytes hold
# 1500, 1500, 1000, 1500, 1500, 1000, 1500, 1500, the same as the channel list the
# document gives with them, and its checksum d8 is right (the payload XORs to 0 since
# every value appears an even number of times, leaving 0x10 ^ 0xc8): no disagreement.
EXAMPLE_HEX = "244d3c10c8dc05dc05e803dc05dc05e803dc05dc05d8"
EXAMPLE_CHANNELS = [1500, 1500, 1000, 1500, 1500, 1000, 1500, 1500]


# --- an independent reference ------------------------------------------------------


def _xor(data):
    """XOR of every byte, written out (not msp.checksum) so the check is independent."""
    c = 0
    for b in data:
        c ^= b
    return c


def reference_parse(data):
    """The parser's specification, written plainly on the whole stream at once.

    At each position: a complete well-formed frame with a good checksum is taken
    whole; a position that cannot start one is skipped by one byte; a header that is
    right so far but runs off the end waits (nothing after it is read). Returns
    (frames, spans, bad_checksums, skipped, waiting).
    """
    frames, spans, bad, skipped = [], [], 0, 0
    n = len(data)
    i = 0
    while i < n:
        if data[i] != ord("$"):
            j = data.find(b"$", i)
            j = n if j < 0 else j
            skipped += j - i
            i = j
            continue
        if (i + 1 < n and data[i + 1] != ord("M")) or (i + 2 < n and data[i + 2] not in b"<>!"):
            skipped += 1
            i += 1
            continue
        if i + 3 >= n or i + 6 + data[i + 3] > n:
            return frames, spans, bad, skipped, n - i
        size = data[i + 3]
        end = i + 6 + size
        if _xor(data[i + 3:end - 1]) != data[end - 1]:
            bad += 1
            skipped += 1
            i += 1
            continue
        frames.append(Frame(chr(data[i + 2]), data[i + 4], bytes(data[i + 5:end - 1])))
        spans.append((i, end))
        i = end
    return frames, spans, bad, skipped, 0


def feed_in_pieces(parser, data, cuts):
    """Feed ``data`` cut at the positions ``cuts``; every frame returned, in order."""
    got = []
    last = 0
    for c in sorted(set(cuts)) + [len(data)]:
        got += parser.feed(data[last:c])
        last = c
    return got


def check_against_reference(data, cuts):
    """The parser, fed in pieces, does exactly what reference_parse says; returns its spans."""
    p = MspParser()
    got = feed_in_pieces(p, data, cuts)
    frames, spans, bad, skipped, waiting = reference_parse(data)
    assert got == frames
    assert (p.frames, p.bad_checksum, p.garbage_bytes, p.pending) == (
        len(frames), bad, skipped, waiting)
    assert p.pending < msp.MAX_FRAME
    # Every byte is in exactly one place, and each frame's checksum verifies in the
    # bytes it came from (recomputed here, not taken from the parser).
    assert sum(b - a for a, b in spans) + p.garbage_bytes + p.pending == len(data)
    for f, (a, b) in zip(got, spans):
        raw = data[a:b]
        assert raw[3] == len(f.payload) == b - a - 6
        assert _xor(raw[3:-1]) == raw[-1]
        assert raw == f.encode()
    return got, spans


# --- exact bytes ------------------------------------------------------------------


def test_example_frame_byte_exact():
    raw = bytes.fromhex(EXAMPLE_HEX)
    assert raw[:5] == b"$M<\x10\xc8"
    assert list(struct.unpack("<8H", raw[5:21])) == EXAMPLE_CHANNELS
    assert msp.set_raw_rc(EXAMPLE_CHANNELS).hex() == EXAMPLE_HEX
    assert msp.set_raw_rc(np.array(EXAMPLE_CHANNELS, dtype=np.int64)).hex() == EXAMPLE_HEX
    assert MspParser().feed(raw) == [Frame("<", 200, raw[5:21])]


def test_other_frames_byte_exact():
    # Worked by hand: size 0 leaves checksum == cmd; 0x02 ^ 0xd9 ^ 0x01 ^ 0x00 == 0xda.
    assert msp.request(msp.MSP_ATTITUDE).hex() == "244d3c006c6c"
    assert msp.request(msp.MSP_ANALOG).hex() == "244d3c006e6e"
    assert msp.set_command(msp.CMD_TAKE_OFF).hex() == "244d3c02d90100da"
    assert msp.set_command(msp.CMD_LAND).hex() == "244d3c02d90200d9"
    assert msp.encode(1, b"\x07", ">").hex() == "244d3e01010707"
    assert msp.encode(5, b"", "!").hex() == "244d21000505"
    assert (msp.MSP_ATTITUDE, msp.MSP_ANALOG, msp.MSP_SET_RAW_RC, msp.MSP_SET_COMMAND) == (
        108, 110, 200, 217)


def test_encode_limits():
    assert len(msp.encode(0, bytes(255))) == 261 == msp.MAX_FRAME
    with pytest.raises(ValueError, match="255 bytes, got 256"):
        msp.encode(1, bytes(256))
    for cmd in (-1, 256, 1.0, True, None):
        with pytest.raises(ValueError, match="0..255"):
            msp.encode(cmd)
    with pytest.raises(ValueError, match="direction"):
        msp.encode(1, b"", "?")
    for code in (-1, 65536, 1.5):
        with pytest.raises(ValueError, match="0..65535"):
            msp.set_command(code)


def test_set_raw_rc_refuses_out_of_range_naming_the_channel():
    ok = list(EXAMPLE_CHANNELS)
    assert msp.set_raw_rc([1000] * 8) and msp.set_raw_rc([2000] * 8)
    for i, bad in [(2, 2001), (0, 999), (7, 2115), (3, 0), (5, 65535)]:
        channels = ok[:i] + [bad] + ok[i + 1:]
        with pytest.raises(ValueError, match=rf"channel {i} \({msp.RC_CHANNELS[i]}\) = {bad} "
                                             r"is outside \[1000, 2000\]"):
            msp.set_raw_rc(channels)
    with pytest.raises(ValueError, match=r"channel 4 \(AUX1\) = 1000 is outside \[1100, 1900\]"):
        msp.set_raw_rc([1500] * 4 + [1000] + [1500] * 3, lo=1100, hi=1900)
    assert msp.set_raw_rc([1100] * 8, lo=1100, hi=1900)[5:7] == struct.pack("<H", 1100)
    with pytest.raises(ValueError, match=r"channel 1 \(PITCH\) = 1500.0"):
        msp.set_raw_rc([1500, 1500.0] + [1500] * 6)
    with pytest.raises(ValueError, match="need 8 channels"):
        msp.set_raw_rc([1500] * 7)
    with pytest.raises(ValueError, match="lo <= hi"):
        msp.set_raw_rc([1500] * 8, lo=2000, hi=1000)


def test_reply_decoders():
    att = msp.encode(msp.MSP_ATTITUDE, struct.pack("<hhh", -123, 45, 359), ">")
    [frame] = MspParser().feed(att)
    assert (frame.direction, frame.cmd) == (">", 108)
    assert msp.decode_attitude(frame.payload) == (-12.3, 4.5, 359.0)
    assert msp.decode_attitude(bytes.fromhex("18fc" "0100" "ffff")) == (-100.0, 0.1, -1.0)
    assert msp.decode_analog(struct.pack("<BHHH", 37, 2, 1023, 150)) == (3.7, 2, 1023, 150)
    assert msp.decode_analog(bytes.fromhex("ff" "0100" "0002" "ffff")) == (25.5, 1, 512, 65535)
    for n in (0, 5, 7, 8):
        assert msp.decode_attitude(bytes(n)) is None
    for n in (0, 6, 8):
        assert msp.decode_analog(bytes(n)) is None


# --- the parser ---------------------------------------------------------------------


def _random_frames(rng, n):
    """n frames with random direction, cmd and payload (sizes 0 to 255)."""
    return [Frame(rng.choice("<>!"), rng.randrange(256),
                  rng.randbytes(rng.choice([0, 1, 2, 6, 7, 16, rng.randrange(256)])))
            for _ in range(n)]


def _garbage(rng, n):
    """n bytes that cannot start a frame (no '$'), so they can never swallow one."""
    return bytes(rng.choice([b for b in range(256) if b != ord("$")]) for _ in range(n))


def test_round_trip_whole_byte_by_byte_and_split():
    rng = random.Random(6)
    frames = _random_frames(rng, 300)
    gaps = [_garbage(rng, rng.choice([0, 0, 1, 3, 40])) for _ in frames]
    stream = b"".join(g + f.encode() for g, f in zip(gaps, frames))
    garbage = sum(map(len, gaps))

    for cuts in ([], list(range(len(stream))),
                 [rng.randrange(len(stream)) for _ in range(500)]):
        p = MspParser()
        assert feed_in_pieces(p, stream, cuts) == frames
        assert (p.frames, p.bad_checksum, p.garbage_bytes, p.pending) == (300, 0, garbage, 0)


def test_split_frame_waits_then_completes():
    raw = bytes.fromhex(EXAMPLE_HEX)
    p = MspParser()
    assert p.feed(raw[:1]) == [] and p.pending == 1
    assert p.feed(raw[1:4]) == [] and p.pending == 4
    assert p.feed(raw[4:-1]) == [] and p.pending == 21
    assert p.feed(raw[-1:] + raw[:3]) == [Frame("<", 200, raw[5:21])]
    assert p.pending == 3 and p.frames == 1
    assert p.feed(b"") == [] and p.pending == 3
    assert p.feed(bytearray(raw[3:8])) + p.feed(memoryview(raw)[8:]) == [
        Frame("<", 200, raw[5:21])]
    assert (p.frames, p.bad_checksum, p.garbage_bytes, p.pending) == (2, 0, 0, 0)


def test_corrupted_checksum_or_payload_is_rejected_and_counted():
    raw = bytearray(bytes.fromhex(EXAMPLE_HEX))
    good = msp.request(msp.MSP_ATTITUDE)
    for index in (21, 12, 4):  # checksum, a payload byte, cmd
        bad = bytearray(raw)
        bad[index] ^= 0x40
        p = MspParser()
        # The good frame after it must still come through: only the '$' of the bad
        # one is dropped and the rest rescanned.
        assert p.feed(bytes(bad) + good) == [Frame("<", 108, b"")]
        assert (p.frames, p.bad_checksum, p.garbage_bytes, p.pending) == (1, 1, 22, 0)


def test_corrupted_size_does_not_swallow_the_next_frame():
    raw = bytearray(bytes.fromhex(EXAMPLE_HEX))
    raw[3] = 0x30  # claims 48 payload bytes: reads into the next frame and beyond
    good = msp.request(msp.MSP_ANALOG)
    tail = bytes(60)
    p = MspParser()
    assert p.feed(bytes(raw) + good) == []
    assert p.pending == 28  # still waiting for the 54 bytes it claims
    assert p.feed(tail) == [Frame("<", 110, b"")]
    assert (p.bad_checksum, p.garbage_bytes, p.pending) == (1, 22 + 60, 0)


def test_buffer_is_bounded():
    p = MspParser()
    blob = b"$M>\xff" + bytes(100_000)  # a 255-byte frame header, then a flood
    assert p.feed(blob) == []
    assert p.pending == 0 and p.garbage_bytes == len(blob) and p.bad_checksum == 1
    assert p.feed(b"$M<\xff" + bytes(200)) == [] and p.pending == 204
    p.reset()
    assert p.pending == 0 and p.garbage_bytes == len(blob) + 204
    assert p.feed(msp.request(1)) == [Frame("<", 1, b"")]


# --- fuzzing ------------------------------------------------------------------------


def _frame_strategy(max_payload=255):
    """Any frame with a payload of at most ``max_payload`` bytes."""
    return st.builds(Frame, st.sampled_from(msp.DIRECTIONS), st.integers(0, 255),
                     st.binary(max_size=max_payload))


# Header fragments, so random streams reach every state of the parser.
_FRAGMENTS = (b"$", b"$M", b"$M<", b"$M>", b"$M!", b"$$M<", b"M<", b"$M<\x00")


def _expand(blob):
    """A random stream made from one binary draw (many small draws are too slow for 10^4).

    Bytes 0x00-0x07 are header fragments; 0x08-0x17 start a valid frame whose size is
    the byte minus 8 and whose cmd and payload are the bytes after it; 0x18-0x1f do
    the same (sizes 0-7) with a wrong checksum; any other byte stands for itself. Small bytes are
    what Hypothesis draws most, so near-frames are common, and it still shrinks the
    blob, hence the stream.
    """
    out = bytearray()
    i = 0
    while i < len(blob):
        v = blob[i]
        i += 1
        if v < len(_FRAGMENTS):
            out += _FRAGMENTS[v]
        elif v < 0x20:
            body = blob[i:i + 1 + (v - 8) % 16]
            i += len(body)
            cmd, payload = (body[0], body[1:]) if body else (0, b"")
            frame = bytearray(msp.encode(cmd, payload, msp.DIRECTIONS[cmd % 3]))
            frame[-1] ^= 0x55 if v >= 0x18 else 0
            out += frame
        else:
            out.append(v)
    return bytes(out)


# Where to cut a stream, drawn as bytes (a list of integers costs more to draw than
# the rest of a test case): each two bytes are one cut, modulo the stream's length.
CUTS = st.binary(max_size=12)


def _cuts(raw, n):
    """Cut positions in a stream of n bytes, from the drawn bytes ``raw``."""
    return [int.from_bytes(raw[i:i + 2], "little") % (n + 1) for i in range(0, len(raw) - 1, 2)]


@FUZZ
@given(blob=st.binary(min_size=16, max_size=300), cuts=CUTS)
def test_fuzz_random_bytes_never_raise_and_only_verified_frames_come_out(blob, cuts):
    stream = _expand(blob)
    check_against_reference(stream, _cuts(cuts, len(stream)))


@FUZZ
@given(frame=_frame_strategy(), index=st.integers(0, 260), flip=st.integers(1, 255),
       cuts=CUTS)
def test_fuzz_single_byte_mutation_is_never_accepted_unless_it_verifies(frame, index, flip,
                                                                        cuts):
    raw = frame.encode()
    index %= len(raw)
    mutated = bytearray(raw)
    mutated[index] ^= flip
    mutated = bytes(mutated)
    after = msp.request(msp.MSP_ATTITUDE)
    # Enough filler (no '$') that any size the mutation claims is read to its end.
    stream = mutated + after + bytes(msp.MAX_FRAME - len(after))
    got, spans = check_against_reference(stream, _cuts(cuts, len(stream)))

    whole_verifies = (mutated[:2] == b"$M" and mutated[2:3] in (b"<", b">", b"!")
                      and mutated[3] == len(mutated) - 6 and _xor(mutated[3:-1]) == mutated[-1])
    if whole_verifies:
        # Only the direction byte can change and still verify (it is not checksummed).
        assert index == 2
        assert got[0] == Frame(chr(mutated[2]), frame.cmd, frame.payload) != frame
        assert spans[0] == (0, len(mutated))
    else:
        # Not the mutated frame; and nothing read from offset 0 at all unless the
        # size byte changed, when a shorter frame may verify by chance (its bytes are
        # checked in check_against_reference).
        assert all((a, b) != (0, len(mutated)) for a, b in spans)
        if index != 3:
            assert not spans or spans[0][0] > 0
    # The frame after it comes through unless a frame that verified by chance covers it.
    start = len(mutated)
    assert (spans and (start, start + len(after)) in spans) or any(
        a < start < b for a, b in spans)


@FUZZ
def _frames_from(blob):
    """Frames made from one binary draw: a byte k gives payload length k % 33 and
    direction (k // 33) % 3; the next byte is cmd, then the payload."""
    frames = []
    i = 0
    while i < len(blob):
        k = blob[i]
        body = blob[i + 1:i + 2 + k % 33]
        i += 1 + len(body)
        frames.append(Frame(msp.DIRECTIONS[k // 33 % 3], body[0] if body else 0,
                            bytes(body[1:])))
    return frames


@FUZZ
@given(blob=st.binary(max_size=150), garbage=st.binary(max_size=120), cuts=CUTS)
def test_fuzz_frames_among_garbage_are_all_recovered(blob, garbage, cuts):
    frames = _frames_from(blob)
    # '$' separates the gaps, so no gap holds one: garbage that cannot start a false
    # frame can never swallow a real one, and every frame must come back.
    gaps = garbage.split(b"$")
    gaps += [b""] * (len(frames) + 1 - len(gaps))
    stream = b"".join(g + f.encode() for g, f in zip(gaps, frames)) + b"".join(
        gaps[len(frames):])
    p = MspParser()
    got = feed_in_pieces(p, stream, _cuts(cuts, len(stream)))
    assert got == frames
    assert (p.frames, p.bad_checksum, p.garbage_bytes, p.pending) == (
        len(frames), 0, len(garbage) - garbage.count(b"$"), 0)
