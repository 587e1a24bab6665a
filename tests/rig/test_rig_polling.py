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


def sensors_frame(force_n: float) -> can.Message:
    db = load_database()
    data = db.sensors.encode({"cable_force": force_n, "position": 0.0})
    return can.Message(arbitration_id=db.sensors.frame_id, data=data, is_extended_id=False)


def polled_link(interface: str = "virtual") -> tuple[can.BusABC, DriveLink]:
    """A drive's bus and a DriveLink whose loop has taken over (no thread receiving)."""
    channel = f"poll-{uuid.uuid4().hex[:8]}"
    drive = can.Bus(interface=interface, channel=channel)
    link = DriveLink(can.Bus(interface=interface, channel=channel))
    link.start()
    assert link.take_over()
    return drive, link


def settle(drive: can.BusABC, frames: list[can.Message]) -> None:
    for m in frames:
        drive.send(m)
    time.sleep(0.05)


@pytest.mark.parametrize("interface", ["virtual", "exo_unix"])
def test_poll_stops_once_the_reply_to_the_last_command_is_in(interface: str) -> None:
    """The DriveStatus echoing the last command sent, then its DriveSensors: nothing newer can be
    waiting, so the poll stops there and leaves the rest (here an out-of-contract extra status)
    to the next poll, which reads it."""
    drive, link = polled_link(interface)
    try:
        c = link.send_disable()
        assert c >= 0
        settle(drive, [status_frame(c, velocity=1.0), sensors_frame(5.0), status_frame(c, velocity=2.0)])
        assert link.poll() == 2
        assert link.status is not None and link.status[1] == pytest.approx(1.0)
        assert link.sensors is not None and link.sensors[1] == pytest.approx(5.0)
        assert link.poll() == 1  # the extra frame, next tick
        assert link.status is not None and link.status[1] == pytest.approx(2.0)
        assert link.poll() == 0
    finally:
        link.close()
        drive.shutdown()


def test_reply_in_from_the_poll_that_received_it_until_the_next_send() -> None:
    """RigPlant.read at the deadline receives again only when the prefetch's poll did not get
    the reply to the last command: reply_in says whether it did, and a new command clears it."""
    drive, link = polled_link()
    try:
        c = link.send_disable()
        assert not link.reply_in
        settle(drive, [status_frame(c), sensors_frame(5.0)])
        assert link.poll() == 2 and link.reply_in
        link.send_disable()
        assert not link.reply_in  # its reply is not in yet
        assert link.poll() == 0 and not link.reply_in
        settle(drive, [status_frame(c)])  # the old command's echo again: not this one's reply
        assert link.poll() == 1 and not link.reply_in
    finally:
        link.close()
        drive.shutdown()


@pytest.mark.parametrize("interface", ["virtual", "exo_unix"])
def test_poll_drains_a_backlog_to_the_latest_reply(interface: str) -> None:
    """Replies to older commands (a drive working through a backlog, a loop that stalled) do not
    stop the poll: it reads on to the reply to the last command."""
    drive, link = polled_link(interface)
    try:
        counters = [link.send_disable() for _ in range(3)]
        assert min(counters) >= 0
        frames = []
        for k, c in enumerate(counters):
            frames += [status_frame(c, velocity=float(k)), sensors_frame(float(k))]
        settle(drive, frames)
        assert link.poll() == 6
        assert link.status is not None and link.status[4] == counters[-1]
        assert link.sensors is not None and link.sensors[1] == pytest.approx(2.0)
    finally:
        link.close()
        drive.shutdown()


def test_a_reply_older_than_the_command_does_not_stop_the_poll() -> None:
    """A DriveStatus that echoes the last counter but arrived before that command was sent (the
    counter wrapped: a reply 256 commands old) is not the reply to it: the poll reads on."""
    drive, link = polled_link()
    try:
        c = link.send_disable()
        settle(drive, [status_frame(c, velocity=1.0), sensors_frame(1.0)])
        link.send_times[c] = time.perf_counter() + 10.0  # as if counter c had been sent again since
        settle(drive, [status_frame(c, velocity=2.0)])
        assert link.poll() == 3
        assert link.status is not None and link.status[1] == pytest.approx(2.0)
    finally:
        link.close()
        drive.shutdown()


def test_frames_of_other_identifiers_do_not_end_the_drain() -> None:
    """On an interface that filters in python-can's software fallback (virtual, udp_multicast),
    recv(0) returns None at the first frame a filter rejects: udp_multicast's echo of our own
    command ended every drain with the drive's reply still waiting. The link sets no filters on
    such a bus and skips other identifiers itself."""
    drive, link = polled_link()
    try:
        assert not link.bus.filters
        c = link.send_disable()
        own = can.Message(arbitration_id=link.command_id, data=bytes(8), is_extended_id=False)
        settle(drive, [own, status_frame(c), sensors_frame(3.0)])
        assert link.poll() == 3
        assert link.received["other"] == 1 and link.received["status"] == 1 and link.received["sensors"] == 1
    finally:
        link.close()
        drive.shutdown()


def test_imu_poll_reads_the_port_descriptor_whole_and_a_port_gone_only_ages() -> None:
    """A pseudo-terminal opened by pyserial is polled through its descriptor: one poll takes
    what the terminal holds (up to its 4095-byte line buffer), the rest the next; a port that went
    away delivers nothing more, and the sample then only ages (the IMU timeout's business)."""
    link = PtyLink()
    reader = ImuReader(open_serial(link.port, 921600))
    try:
        assert reader._fd is not None  # the descriptor path, not pyserial's read
        reader.start()
        assert reader.take_over()
        n = 4096 // 22 + 20
        for k in range(n):
            assert link.write(encode_frame(k, 2000 * k, 0.1 * k, 0.0, 0.0))
        time.sleep(0.05)
        got = reader.poll()
        assert got >= 4095 - 22  # the terminal's line buffer, whole frames or not
        for _ in range(50):  # the rest, as the terminal hands it over
            if got == 22 * n:
                break
            time.sleep(0.01)
            got += reader.poll()
        assert got == 22 * n
        assert reader.parser.frames == n and reader.parser.lost == 0
        latest = reader.parser.latest
        assert latest is not None and latest[4] == n - 1
        assert reader.poll() == 0
        link.close()  # the IMU's end goes away
        assert reader.poll() == 0
        assert reader.parser.latest == latest  # nothing new: its age grows
    finally:
        reader.close()
        link.close()
