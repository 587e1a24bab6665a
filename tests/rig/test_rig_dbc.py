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
        0x200: "DriveCommand", 0x281: "DriveStatus", 0x282: "DriveSensors"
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
