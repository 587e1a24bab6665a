"""The loop's own receiving (take_over / poll / hand_back): once the loop has taken over, the
receive threads leave every frame to it; poll drains what is waiting without blocking; the
threads receive again after hand_back."""

from __future__ import annotations

import time
import uuid

import can
import pytest

from exo_cli.rig.dbc import load_database
from exo_cli.rig.drive import DriveLink
from exo_cli.rig.emulator import PtyLink
from exo_cli.rig.imu import ImuReader, encode_frame, open_serial


def status_frame(counter: int, velocity: float = 1.5) -> can.Message:
    db = load_database()
    data = db.status.encode({"velocity": velocity, "current": 0.25, "flags": 0, "counter_echo": counter})
    return can.Message(arbitration_id=db.status.frame_id, data=data, is_extended_id=False)


def wait_for(cond: object, timeout_s: float = 2.0) -> bool:
    end = time.perf_counter() + timeout_s
    while time.perf_counter() < end:
        if cond():  # type: ignore[operator]
            return True
        time.sleep(0.002)
    return False


def test_drive_link_polled_by_the_loop_then_handed_back() -> None:
    channel = f"poll-{uuid.uuid4().hex[:8]}"
    drive = can.Bus(interface="virtual", channel=channel)
    link = DriveLink(can.Bus(interface="virtual", channel=channel))
    link.start()
    try:
        drive.send(status_frame(1))
        assert wait_for(lambda: link.received["status"] == 1)  # the thread received it
        assert link.take_over()
        for c in (2, 3, 4):
            drive.send(status_frame(c, velocity=float(c)))
        time.sleep(0.05)
        assert link.received["status"] == 1  # the thread left them on the bus
        t0 = time.perf_counter()
        assert link.poll() == 3
        assert time.perf_counter() - t0 < 0.01  # never waits
        assert link.status is not None and link.status[4] == 4 and link.status[1] == pytest.approx(4.0)
        assert link.poll() == 0
        link.hand_back()
        drive.send(status_frame(5))
        assert wait_for(lambda: link.received["status"] == 5)
        assert link.status is not None and link.status[4] == 5
    finally:
        link.close()
        drive.shutdown()


def test_imu_polled_by_the_loop_dates_frames_at_the_previous_poll() -> None:
    link = PtyLink()
    reader = ImuReader(open_serial(link.port, 921600))
    reader.start()
    try:
        link.write(encode_frame(0, 0, 1.0, 0.0, 0.0))
        assert wait_for(lambda: reader.parser.frames == 1)
        assert reader.take_over()
        reader.poll()  # the loop's first tick
        t_prev = time.perf_counter()
        link.write(encode_frame(1, 2000, 2.0, 0.0, 0.0))
        link.write(encode_frame(2, 4000, 3.0, 0.0, 0.0))
        time.sleep(0.05)
        assert reader.parser.frames == 1  # the thread stands by
        assert reader.poll() == 44
        latest = reader.parser.latest
        assert latest is not None and latest[4] == 2
        # dated no later than the previous poll: its age is never underestimated
        assert latest[0] <= t_prev
        reader.hand_back()
        link.write(encode_frame(3, 6000, 4.0, 0.0, 0.0))
        assert wait_for(lambda: reader.parser.frames == 4)
    finally:
        reader.close()
        link.close()
