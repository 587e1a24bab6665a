"""The shipped DBC file encodes and decodes every frame of design/rig-interface.md exactly:
each test packs the bytes by hand with struct from the interface tables and compares."""

from __future__ import annotations

import struct

import pytest

from exo_cli.rig.dbc import dbc_path, load_database


@pytest.fixture(scope="module")
def db():
    return load_database()


def test_dbc_is_package_data_and_loads_with_cantools() -> None:
    import cantools

    path = dbc_path()
    assert path.name == "exo_rig.dbc" and path.is_file()
    raw = cantools.database.load_file(str(path))
    assert {m.frame_id: m.name for m in raw.messages} == {
        0x200: "DriveCommand",
        0x281: "DriveStatus",
        0x282: "DriveSensors",
    }
    for m in raw.messages:
        assert m.length == 8 and not m.is_extended_frame
        assert all(s.byte_order == "little_endian" for s in m.signals)


def test_drive_command_0x200(db) -> None:
    # bytes 0-3 int32 velocity_ref 0.001 rad/s; 4-5 int16 current_ref 1 mA; 6 mode; 7 counter
    cases = [(12.345, -1.5, 1, 7), (-157.08, 0.0, 1, 255), (0.0, 2.25, 2, 0), (0.0, 0.0, 0, 128)]
    for vel, cur, mode, counter in cases:
        packed = struct.pack("<ihBB", round(vel / 0.001), round(cur / 0.001), mode, counter)
        data = db.command.encode({"velocity_ref": vel, "current_ref": cur, "mode": mode, "counter": counter})
        assert bytes(data) == packed
        d = db.command.decode(packed, decode_choices=False)
        assert d["velocity_ref"] == pytest.approx(vel, abs=5e-4)
        assert d["current_ref"] == pytest.approx(cur, abs=5e-4)
        assert (d["mode"], d["counter"]) == (mode, counter)


def test_drive_command_range_checks(db) -> None:
    base = {"velocity_ref": 0.0, "current_ref": 0.0, "counter": 0}
    from cantools.database.errors import EncodeError

    with pytest.raises(EncodeError):
        db.command.encode({**base, "mode": 3})  # rig-interface.md: modes 0, 1, 2 only
    with pytest.raises(EncodeError):
        db.command.encode({**base, "mode": 1, "current_ref": 40.0})  # int16 mA: +-32.767 A


def test_drive_status_0x281(db) -> None:
    # bytes 0-3 int32 velocity 0.001 rad/s; 4-5 int16 current 1 mA; 6 flags; 7 counter_echo
    for vel, cur, flags, echo in [(-3.2, 0.75, 0x01, 9), (150.0, -12.0, 0x1F, 255), (0.0, 0.0, 0x10, 0)]:
        packed = struct.pack("<ihBB", round(vel / 0.001), round(cur / 0.001), flags, echo)
        d = db.status.decode(packed, decode_choices=False)
        assert d["velocity"] == pytest.approx(vel, abs=5e-4)
        assert d["current"] == pytest.approx(cur, abs=5e-4)
        assert (d["flags"], d["counter_echo"]) == (flags, echo)
        fields = {"velocity": vel, "current": cur, "flags": flags, "counter_echo": echo}
        assert bytes(db.status.encode(fields)) == packed


def test_drive_sensors_0x282(db) -> None:
    # bytes 0-3 int32 cable_force 0.01 N; 4-7 int32 position 0.0001 rad
    for force, pos in [(201.37, 12.3456), (-5.5, -1234.5678), (0.0, 0.0), (1499.99, 200000.0)]:
        packed = struct.pack("<ii", round(force / 0.01), round(pos / 0.0001))
        d = db.sensors.decode(packed, decode_choices=False)
        assert d["cable_force"] == pytest.approx(force, abs=5e-3)
        assert d["position"] == pytest.approx(pos, abs=5e-5)
        assert bytes(db.sensors.encode({"cable_force": force, "position": pos})) == packed


def test_signed_fields_are_twos_complement(db) -> None:
    d = db.status.decode(bytes([0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0x00, 0x00]), decode_choices=False)
    assert d["velocity"] == pytest.approx(-0.001) and d["current"] == pytest.approx(-0.001)


# --- the fast path (exo_cli.rig.dbc.FrameCodec) against cantools, fuzzed ----------------------
def _messages(db):
    return [db.command, db.status, db.sensors]


def test_every_frame_of_the_shipped_dbc_has_a_fast_path(db) -> None:
    from exo_cli.rig.dbc import FrameCodec, codec_for

    for m in _messages(db):
        codec = codec_for(m)
        assert isinstance(codec, FrameCodec), m.name
        assert codec.names == tuple(s.name for s in sorted(m.signals, key=lambda s: s.start))


def _random_value(rng, signal, inside: bool) -> float | int:
    lo, hi = signal.minimum, signal.maximum
    if not inside:  # just outside the range, or far outside, or a value-table entry
        pick = rng.random()
        step = abs(signal.conversion.scale)
        if pick < 0.4:
            return hi + step * rng.uniform(0.01, 3.0)
        if pick < 0.8:
            return lo - step * rng.uniform(0.01, 3.0)
        return rng.choice([float("nan"), hi * 10, lo * 10])
    if signal.conversion.scale == 1 and signal.conversion.offset == 0 and not signal.is_float:
        return rng.randint(int(lo), int(hi))
    return rng.uniform(lo, hi) if rng.random() < 0.9 else rng.choice([lo, hi, 0.0])


def test_fast_encode_agrees_with_cantools_on_random_values(db) -> None:
    """The same bytes for values in range, and the same refusal for values out of it."""
    import random

    from exo_cli.rig.dbc import codec_for

    rng = random.Random(13)
    for m in _messages(db):
        codec = codec_for(m)
        signals = {s.name: s for s in m.signals}
        accepted = refused = 0
        for trial in range(3000):
            out_of_range = trial % 5 == 0
            bad = rng.choice(codec.names) if out_of_range else None
            values = {n: _random_value(rng, signals[n], inside=n != bad) for n in codec.names}
            try:
                want = bytes(m.encode(values))
            except Exception:
                want = None
            try:
                got = codec.encode(*(values[n] for n in codec.names))
            except (ValueError, OverflowError):
                got = None
            assert got == want, (m.name, values, got, want)
            accepted += want is not None
            refused += want is None
        assert accepted > 2000 and refused > 300, (m.name, accepted, refused)


def test_fast_decode_agrees_with_cantools_on_random_frames(db) -> None:
    import random

    from exo_cli.rig.dbc import codec_for

    rng = random.Random(31)
    for m in _messages(db):
        codec = codec_for(m)
        for _ in range(5000):
            data = bytes(rng.getrandbits(8) for _ in range(8))
            want = m.decode(data, decode_choices=False)
            got = codec.decode(data)
            assert got == tuple(want[n] for n in codec.names), (m.name, data.hex())
            assert [type(v) for v in got] == [type(want[n]) for n in codec.names]
        # a frame longer than the message is cut, as cantools does by default; a shorter one refused
        data = bytes(rng.getrandbits(8) for _ in range(12))
        assert codec.decode(data) == tuple(m.decode(data, decode_choices=False)[n] for n in codec.names)
        with pytest.raises(ValueError):
            codec.decode(data[:7])
        with pytest.raises(Exception):  # noqa: B017 - cantools' DecodeError
            m.decode(data[:7])


def test_a_layout_without_a_fast_path_falls_back_to_cantools(tmp_path) -> None:
    """A DBC the struct path cannot express (a 12-bit field, a big-endian one) still works,
    through cantools: the DBC, not the Python, decides the layout."""
    import cantools

    from exo_cli.rig.dbc import CantoolsCodec, codec_for, frame_codec

    dbc = tmp_path / "odd.dbc"
    dbc.write_text(
        'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: A B\n\n'
        "BO_ 641 DriveStatus: 8 B\n"
        ' SG_ velocity : 0|12@1- (0.01,0) [-20.48|20.47] "rad/s" A\n'
        ' SG_ current : 23|16@0- (0.001,0) [-32.768|32.767] "A" A\n'
        ' SG_ flags : 48|8@1+ (1,0) [0|255] "" A\n'
        ' SG_ counter_echo : 56|8@1+ (1,0) [0|255] "" A\n'
    )
    m = cantools.database.load_file(str(dbc)).get_message_by_name("DriveStatus")
    assert frame_codec(m) is None
    codec = codec_for(m)
    assert isinstance(codec, CantoolsCodec)
    data = codec.encode(*(dict(velocity=1.25, current=-0.5, flags=3, counter_echo=9)[n] for n in codec.names))
    d = dict(zip(codec.names, codec.decode(data), strict=True))
    assert d["velocity"] == pytest.approx(1.25) and d["current"] == pytest.approx(-0.5) and d["flags"] == 3
    with pytest.raises(ValueError):
        codec.encode(*(dict(velocity=99.0, current=0.0, flags=0, counter_echo=0)[n] for n in codec.names))
