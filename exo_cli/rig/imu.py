"""The trunk IMU's serial frames (``design/rig-interface.md``, "IMU serial line").

A frame is 22 bytes, little-endian: sync 0xA5 0x5A, ``sequence`` uint16, ``timestamp_us``
uint32, ``pitch_deg`` / ``pitch_rate_dps`` / ``pitch_acc_dps2`` float32, and a CRC-16/CCITT-FALSE
over bytes 2-19. Degrees exist only here, at the wire: :class:`ImuParser` hands out SI radians.

:class:`ImuParser` is the byte-level state machine (robust to any split of the byte stream into
reads, resynchronises on the sync bytes after garbage, drops and counts bad-CRC frames, counts
sequence gaps as lost frames and repeated sequences as duplicates: a frozen IMU repeating its
last frame never refreshes the sample's age). :class:`ImuReader` runs it in its own thread over
a pyserial port and exposes the latest valid sample and its arrival time
(``time.perf_counter``), so that the control loop reads it without waiting.
"""

from __future__ import annotations

import binascii
import contextlib
import functools
import os
import struct
import threading
import time
from dataclasses import dataclass
from typing import Any

from exo_cli.rig.handover import Handover
from exo_cli.units import DEG

SYNC = b"\xa5\x5a"  #: rig-interface.md: bytes 0-1
FRAME_BYTES = 22  #: rig-interface.md: "Frame, 22 bytes"
_BODY = struct.Struct("<HIfff")  #: bytes 2-19: sequence, timestamp_us, pitch, rate, acceleration
_CRC = struct.Struct("<H")  #: bytes 20-21
_INQ = struct.Struct("I")  #: TIOCINQ's int: bytes waiting in the terminal's input queue
_INQ_ZERO = bytes(_INQ.size)


def crc16_ccitt_false(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: polynomial 0x1021, initial 0xFFFF, no reflection, no final XOR
    (rig-interface.md; check value 0x29B1 for b"123456789"). ``binascii.crc_hqx`` is exactly
    this MSB-first CRC-CCITT with a caller-given initial value, in C."""
    return binascii.crc_hqx(data, crc)


def encode_frame(
    sequence: int,
    timestamp_us: int,
    pitch_deg: float,
    pitch_rate_dps: float,
    pitch_acc_dps2: float,
    *,
    corrupt_crc: bool = False,
) -> bytes:
    """One IMU frame as the IMU sends it (the emulator's side). ``corrupt_crc`` flips the CRC
    (a fault to inject)."""
    body = _BODY.pack(sequence & 0xFFFF, timestamp_us & 0xFFFFFFFF, pitch_deg, pitch_rate_dps, pitch_acc_dps2)
    crc = crc16_ccitt_false(body)
    if corrupt_crc:
        crc ^= 0x5A5A
    return SYNC + body + _CRC.pack(crc)


@dataclass
class ImuSample:
    """A decoded frame, SI units."""

    sequence: int
    timestamp_us: int
    pitch_rad: float
    pitch_rate_rad_s: float
    pitch_acc_rad_s2: float


class ImuParser:
    """Feed bytes in any pieces; complete valid frames update :attr:`latest`.

    ``latest`` is one tuple ``(arrival_s, pitch_rad, pitch_rate_rad_s, pitch_acc_rad_s2,
    sequence)``, replaced whole (a single reference assignment, atomic under the interpreter
    lock), so a reader in another thread never sees half of one frame and half of another.
    """

    #: the host-minus-IMU clock offset may creep up this much per frame (500 ppm at 500 Hz): the
    #: two clocks drift apart, and the smallest offset seen must follow them
    OFFSET_CREEP_S = 1e-6

    def __init__(self) -> None:
        self.buf = bytearray()
        self._offset_s: float | None = None  #: smallest host arrival minus IMU timestamp
        self._ts_last = -1
        self._ts_wraps = 0
        self.latest: tuple[float, float, float, float, int] | None = None
        self.frames = 0  #: valid frames
        self.bad_crc = 0  #: candidate frames dropped for a bad CRC
        self.lost = 0  #: frames missing according to the sequence counter
        self.duplicates = 0  #: valid frames repeating the previous sequence (a frozen IMU)
        self.garbage_bytes = 0  #: bytes skipped while looking for the sync
        self._last_seq: int | None = None

    def feed(self, data: bytes | bytearray, arrival_s: float) -> int:
        """Parse ``data`` (appended to what is pending); return the number of valid new frames."""
        buf = self.buf
        buf += data
        n = len(buf)
        i = 0
        new = 0
        while True:
            j = buf.find(SYNC, i)
            if j < 0:
                # keep a trailing 0xA5: it may be the first half of the next sync
                keep = 1 if n > i and buf[n - 1] == 0xA5 else 0
                self.garbage_bytes += n - i - keep
                i = n - keep
                break
            self.garbage_bytes += j - i
            if n - j < FRAME_BYTES:
                i = j  # an incomplete frame: wait for the rest
                break
            (crc,) = _CRC.unpack_from(buf, j + 20)
            if binascii.crc_hqx(memoryview(buf)[j + 2 : j + 20], 0xFFFF) != crc:
                # a corrupted frame, or a false sync inside garbage: resynchronise one byte on
                self.bad_crc += 1
                i = j + 1
                continue
            seq, ts, pitch, rate, acc = _BODY.unpack_from(buf, j + 2)
            i = j + FRAME_BYTES
            last = self._last_seq
            if last is not None:
                if seq == last:
                    self.duplicates += 1  # no new information: the sample's age keeps growing
                    continue
                self.lost += (seq - last - 1) & 0xFFFF
            self._last_seq = seq
            self.frames += 1
            new += 1
            # degrees on the wire, radians from here on (rig-interface.md field units)
            self.latest = (self._arrival(ts, arrival_s), pitch * DEG, rate * DEG, acc * DEG, seq)
        if i:
            del buf[:i]
        return new

    def _arrival(self, ts_us: int, read_s: float) -> float:
        """When the frame most likely arrived: the IMU's own timestamp on the host clock (the
        smallest offset seen, creeping up to follow clock drift), if that is earlier than the
        moment this thread got to read it (a reader that waited for the interpreter lock would
        otherwise make an old frame look fresh). Never later than the read."""
        if ts_us < self._ts_last and self._ts_last - ts_us > 0x80000000:
            self._ts_wraps += 1  # timestamp_us wraps every 71.6 min (rig-interface.md uint32)
        self._ts_last = ts_us
        imu_s = (self._ts_wraps * 0x100000000 + ts_us) * 1e-6
        offset = read_s - imu_s
        if self._offset_s is None or offset < self._offset_s + self.OFFSET_CREEP_S:
            self._offset_s = offset
        else:
            self._offset_s += self.OFFSET_CREEP_S
        if offset - self._offset_s > 1.0:  # the IMU restarted its clock: start over
            self._offset_s = offset
        return min(read_s, imu_s + self._offset_s)

    def stats(self) -> dict[str, int]:
        return {
            "frames": self.frames,
            "bad_crc": self.bad_crc,
            "lost": self.lost,
            "duplicates": self.duplicates,
            "garbage_bytes": self.garbage_bytes,
        }


def decode_frame(frame: bytes) -> ImuSample:
    """Decode one whole frame (tests and tools); raises ValueError for a bad one."""
    if len(frame) != FRAME_BYTES or frame[:2] != SYNC:
        raise ValueError("not a 22-byte IMU frame starting with 0xA5 0x5A")
    (crc,) = _CRC.unpack_from(frame, 20)
    if crc16_ccitt_false(frame[2:20]) != crc:
        raise ValueError("bad CRC")
    seq, ts, pitch, rate, acc = _BODY.unpack_from(frame, 2)
    return ImuSample(seq, ts, pitch * DEG, rate * DEG, acc * DEG)


def open_serial(port: str, baudrate: int, timeout_s: float = 0.01) -> Any:
    """Open ``port`` with pyserial, 8N1 (rig-interface.md); a URL (``loop://``, ``socket://``)
    works too. Imported here so that ``exo --help`` never pays for pyserial."""
    import serial

    ser = serial.serial_for_url(
        port,
        baudrate=baudrate,
        bytesize=8,
        parity="N",
        stopbits=1,
        timeout=timeout_s,
        do_not_open=False,
    )
    # a USB-serial adapter buffers for up to 16 ms by default: ask the driver not to
    # (not supported on pseudo-terminals and URLs: ignored there)
    setter = getattr(ser, "set_low_latency_mode", None)
    if setter is not None:
        with contextlib.suppress(OSError, ValueError, NotImplementedError, AttributeError):
            setter(True)
    return ser


class ImuReader:
    """Reads the IMU in its own thread, or in the control loop's ticks after :meth:`take_over`
    (:meth:`poll`); :attr:`parser.latest` is the latest valid sample.

    Each read blocks for the first byte (at most ``timeout_s``, so that :meth:`close` is
    prompt) and then takes whatever else is waiting, so a frame is parsed as soon as it has
    arrived rather than when some fixed-size read fills up.
    """

    def __init__(self, ser: Any, *, name: str = "imu-reader") -> None:
        self.ser = ser
        self.parser = ImuParser()
        self.read_errors = 0
        self.error: str | None = None
        self._stop = threading.Event()
        self._handover = Handover()
        self._last_poll = time.perf_counter()
        # a port pyserial opened as a file descriptor (PosixSerial: non-blocking): poll asks the
        # terminal what is waiting and reads exactly that, two system calls, one when nothing is,
        # instead of pyserial's in_waiting, select and read (benchmarks/profile_tick.py);
        # anything else (a URL handler, another platform) through pyserial
        fd = getattr(ser, "fd", None)
        self._fd: int | None = None
        self._inq: Any = None
        if isinstance(fd, int) and fd >= 0:
            with contextlib.suppress(OSError, ImportError):
                import fcntl
                import termios

                if not os.get_blocking(fd):
                    self._inq = functools.partial(fcntl.ioctl, fd, termios.TIOCINQ, _INQ_ZERO)
                    self._fd = fd
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        ser = self.ser
        parser = self.parser
        perf = time.perf_counter
        while not self._stop.is_set():
            if not self._handover.thread_may_receive():
                continue
            try:
                data = ser.read(1)
                if not data:
                    continue
                waiting = ser.in_waiting
                if waiting:
                    data += ser.read(waiting)
            except Exception as err:  # a port that went away: stop reading, the age grows
                self._read_failed(err)
                if self._stop.wait(0.05):
                    break
                continue
            parser.feed(data, perf())

    def _read_failed(self, err: Exception) -> None:
        self.read_errors += 1
        self.error = f"{type(err).__name__}: {err}"

    def take_over(self, timeout_s: float = 0.1) -> bool:
        """From now on the caller reads, with :meth:`poll`; the thread stands by. True once the
        thread is out of its last read (which waits ``timeout_s`` of the port at most)."""
        self._last_poll = time.perf_counter()
        return self._handover.take_over(timeout_s)

    def hand_back(self) -> None:
        """The thread reads again."""
        self._handover.hand_back()

    def poll(self) -> int:
        """Parse every byte waiting on the port now (never blocks); how many there were.

        A frame read here arrived at some time since the previous poll: it is dated at that
        previous poll, so its age is overestimated by up to one tick, never underestimated (the
        IMU timeout then fires up to a tick early, not late)."""
        now = time.perf_counter()
        stamp, self._last_poll = self._last_poll, now
        fd = self._fd
        try:
            if fd is not None:
                # TIOCINQ first: a read of a terminal with nothing in its line discipline waits
                # for the kernel worker that pushes the driver's bytes (flush_work), a normal-
                # priority thread the real-time loop must then wait for; the ioctl never does.
                # One look per tick: bytes that arrive after it are read by the next poll (and
                # dated at this one, so never younger than they are), which saves the tick a
                # second system call whenever a frame was waiting (benchmarks/bench_wake_cost.py:
                # a system call right after the loop's sleep costs this VM 13-19x its warm cost)
                waiting = _INQ.unpack(self._inq())[0]
                if not waiting:
                    return 0
                data = os.read(fd, waiting)
                if not data:  # end of file: the line hung up (pyserial raises here too)
                    self._read_failed(OSError("the serial port reports end of file (disconnected?)"))
                    return 0
            else:
                waiting = self.ser.in_waiting
                if not waiting:
                    return 0
                data = self.ser.read(waiting)
        except Exception as err:
            self._read_failed(err)
            return 0
        self.parser.feed(data, stamp)
        return len(data)

    def close(self) -> None:
        self._stop.set()
        self._handover.hand_back()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)
        with contextlib.suppress(Exception):
            self.ser.close()
