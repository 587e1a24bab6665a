"""The IMU serial frame (design/rig-interface.md, "IMU serial line"): CRC-16/CCITT-FALSE, the
22-byte frame, and a parser that survives garbage, bad CRCs, lost and repeated frames and any
split of the byte stream; the reader thread over a real pseudo-terminal."""

from __future__ import annotations

import math
import random
import struct
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from exo_cli.rig.imu import (
    FRAME_BYTES,
    ImuParser,
    ImuReader,
    crc16_ccitt_false,
    decode_frame,
    encode_frame,
    open_serial,
)


def crc_reference(data: bytes) -> int:
    """Bit by bit, straight from the definition: poly 0x1021, init 0xFFFF, no reflection, no xorout."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def test_crc_check_value() -> None:
    assert crc16_ccitt_false(b"123456789") == 0x29B1  # rig-interface.md
    assert crc_reference(b"123456789") == 0x29B1


@given(st.binary(min_size=0, max_size=64))
def test_crc_matches_reference(data: bytes) -> None:
    assert crc16_ccitt_false(data) == crc_reference(data)


def test_frame_layout_by_hand() -> None:
    frame = encode_frame(0x1234, 0xDEADBEEF, 45.0, -10.0, 100.0)
    assert len(frame) == FRAME_BYTES == 22
    assert frame[:2] == b"\xa5\x5a"
    seq, ts, pitch, rate, acc = struct.unpack_from("<HIfff", frame, 2)
    assert (seq, ts) == (0x1234, 0xDEADBEEF) and (pitch, rate, acc) == (45.0, -10.0, 100.0)
    (crc,) = struct.unpack_from("<H", frame, 20)
    assert crc == crc_reference(frame[2:20])
    s = decode_frame(frame)
    # degrees on the wire, radians inside
    assert s.pitch_rad == pytest.approx(math.pi / 4)
    assert s.pitch_rate_rad_s == pytest.approx(math.radians(-10.0))
    assert s.pitch_acc_rad_s2 == pytest.approx(math.radians(100.0))


def frames(n: int, start: int = 0) -> list[bytes]:
    return [encode_frame(start + i, 1000 * i, float(i), 0.5, -0.25) for i in range(n)]


def test_arrival_is_dated_back_by_the_imu_clock() -> None:
    """A frame read late (the reader waited for the interpreter lock) keeps the arrival its
    timestamp implies, so its age is not underestimated; a frame read on time keeps its read
    time."""
    p = ImuParser()
    for i in range(10):  # on time: 2 ms apart on both clocks
        p.feed(encode_frame(i, 100_000 + 2000 * i, 0.0, 0.0, 0.0), 10.0 + 0.002 * i)
    assert p.latest is not None and p.latest[0] == pytest.approx(10.018)
    p.feed(encode_frame(10, 100_000 + 2000 * 10, 0.0, 0.0, 0.0), 10.035)  # read 15 ms late
    assert p.latest is not None and p.latest[0] == pytest.approx(10.020, abs=1e-4)
    # timestamp_us wraps (uint32): the estimate carries on across the wrap
    q = ImuParser()
    base = 2**32 - 3000
    for i in range(4):
        q.feed(encode_frame(i, (base + 2000 * i) % 2**32, 0.0, 0.0, 0.0), 5.0 + 0.002 * i)
    assert q.latest is not None and q.latest[0] == pytest.approx(5.006)


def test_parser_whole_frames() -> None:
    p = ImuParser()
    assert p.feed(b"".join(frames(5)), 1.0) == 5
    assert p.latest is not None
    t, pitch, _rate, _acc, seq = p.latest
    assert (t, seq) == (1.0, 4) and pitch == pytest.approx(math.radians(4.0))
    assert p.stats() == {"frames": 5, "bad_crc": 0, "lost": 0, "duplicates": 0, "garbage_bytes": 0}


def test_parser_byte_by_byte() -> None:
    p = ImuParser()
    stream = b"".join(frames(3))
    got = [p.feed(stream[i : i + 1], float(i)) for i in range(len(stream))]
    assert sum(got) == 3
    assert [i for i, g in enumerate(got) if g] == [21, 43, 65]  # each frame when its last byte arrives


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(min_value=1, max_value=40), min_size=1, max_size=60), st.integers(0, 2**32 - 1))
def test_parser_any_split_with_garbage(cuts: list[int], seed: int) -> None:
    rng = random.Random(seed)
    good = frames(8)
    stream = bytearray()
    for f in good:
        # garbage between frames, sometimes with false syncs in it
        junk = bytes(rng.choice([0xA5, 0x5A, rng.randrange(256)]) for _ in range(rng.randrange(0, 30)))
        stream += junk + f
    p = ImuParser()
    i = 0
    n = 0
    for c in cuts * 100:
        if i >= len(stream):
            break
        n += p.feed(bytes(stream[i : i + c]), 0.0)
        i += c
    if i < len(stream):
        n += p.feed(bytes(stream[i:]), 0.0)
    assert n == 8  # every real frame, never one made of garbage
    assert p.latest is not None and p.latest[4] == 7
    assert p.lost == 0


def test_parser_bad_crc_dropped_and_counted() -> None:
    p = ImuParser()
    f = frames(3)
    bad = encode_frame(99, 0, 1e6, 0.0, 0.0, corrupt_crc=True)
    assert p.feed(f[0] + bad + f[1] + f[2], 0.0) == 3
    assert p.bad_crc >= 1
    assert p.latest is not None and p.latest[1] < 1.0  # the corrupt 1e6 deg never got through


def test_parser_counts_sequence_gaps_and_wraps() -> None:
    p = ImuParser()
    seqs = [65533, 65534, 65535, 0, 1, 5, 6]  # wraps mod 65536, then 3 frames lost
    p.feed(b"".join(encode_frame(s, 0, 0.0, 0.0, 0.0) for s in seqs), 0.0)
    assert p.frames == 7 and p.lost == 3


def test_repeated_frame_does_not_refresh_the_sample() -> None:
    p = ImuParser()
    f = encode_frame(10, 0, 3.0, 0.0, 0.0)
    p.feed(f, 1.0)
    p.feed(f, 2.0)  # a frozen IMU repeating its last frame
    p.feed(f, 3.0)
    assert p.latest is not None and p.latest[0] == 1.0  # its age keeps growing
    assert p.duplicates == 2 and p.frames == 1


def test_non_finite_angle_passes_through_for_the_supervisor() -> None:
    p = ImuParser()
    p.feed(encode_frame(1, 0, math.nan, 0.0, 0.0), 0.0)
    assert p.latest is not None and math.isnan(p.latest[1])


def test_trailing_half_sync_is_kept() -> None:
    p = ImuParser()
    f = frames(1)[0]
    assert p.feed(b"\x00\x01" + f[:1], 0.0) == 0
    assert p.feed(f[1:], 0.0) == 1
    assert p.garbage_bytes == 2


def test_reader_thread_over_a_pseudo_terminal() -> None:
    from exo_cli.rig.emulator import PtyLink

    link = PtyLink()
    reader = ImuReader(open_serial(link.port, 921600))
    reader.start()
    try:
        junk = bytes(random.Random(1).randrange(256) for _ in range(100))
        assert link.write(junk)
        t_sent = []
        for i in range(20):
            if i == 10:
                link.write(encode_frame(50, 0, 0.0, 0.0, 0.0, corrupt_crc=True))
            t_sent.append(time.perf_counter())
            link.write(encode_frame(i, int(t_sent[-1] * 1e6), float(i), 0.5, -0.25))
            time.sleep(0.002)
        deadline = time.perf_counter() + 2.0
        while reader.parser.frames < 20 and time.perf_counter() < deadline:
            time.sleep(0.01)
        p = reader.parser
        assert p.frames == 20 and p.bad_crc >= 1 and p.lost == 0 and p.garbage_bytes > 0
        assert p.latest is not None and p.latest[4] == 19
        # arrival on the perf_counter clock, not before the frame was written
        assert p.latest[0] >= t_sent[-1] - 1e-4
    finally:
        reader.close()
        link.close()
