"""What the rig plant needs of a drive link, whatever protocol the drive speaks (``design/drives.md``).

A small interface with its back ends chosen by configuration (``[drive] protocol``), in the
spirit of python-can's ``can.Bus`` and opensourceleg's actuators: the plant
(:class:`~exo_cli.rig.plant.RigPlant`), the controller, the supervisor and the trial file see
the same thing from every drive:

* :attr:`DriveBackend.status`: ``(arrival_s, velocity_rad_s, current_a, flags, counter_echo)``
  of the latest drive status, ``flags`` in the bits of ``design/rig-interface.md`` 0x281 byte 6
  (bit 0 enabled, bit 1 fault, 2 over-current, 3 over-temperature, 4 watchdog), ``counter_echo``
  the counter of the last command the drive answered;
* :attr:`DriveBackend.sensors`: ``(arrival_s, cable_force_n, position_rad)``;
* :meth:`DriveBackend.send` one command now (mode 0 disabled, 1 velocity, 2 current),
  :meth:`DriveBackend.send_stop` one step of the protocol's safety stop;
* :meth:`DriveBackend.poll` drains the bus from the loop's thread, :meth:`take_over` /
  :meth:`hand_back` move receiving between the receive thread and the loop;
* :meth:`DriveBackend.bring_up` the protocol's start-up, :meth:`watch` the per-tick checks of
  what only the protocol knows (a heartbeat), :meth:`fault_detail` the protocol's own words for
  a fault (an EMCY decoded, an ODrive axis error) added to the stop's reason, :meth:`identity`
  what the trial file records of the drive.

Arrival times are ``time.perf_counter`` seconds, values SI and in the drive's own direction
(the plant applies ``[drive] direction``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any


class DriveBackend(ABC):
    """One drive on one CAN bus (see the module docstring)."""

    #: the rig file's ``[drive] protocol``
    protocol: str = ""
    #: (arrival_s, velocity_rad_s, current_a, flags, counter_echo) of the latest status, or None
    status: tuple[float, float, float, int, int] | None = None
    #: (arrival_s, cable_force_n, position_rad) of the latest sensors, or None
    sensors: tuple[float, float, float] | None = None
    #: the counter of the last command sent (+1 mod 256 per command)
    counter: int = 255
    #: perf_counter time each counter value was last sent
    send_times: list[float]
    last_send_s: float = 0.0
    sent: int = 0
    send_errors: int = 0
    last_send_error: str | None = None
    received: dict[str, int]
    #: the drive reports the load cell itself (its ``sensors[1]``): False where it carries none
    force_from_drive: bool = True

    # --- life cycle -------------------------------------------------------------------------
    @abstractmethod
    def start(self) -> None:
        """Start the receive thread."""

    @abstractmethod
    def bring_up(self, timeout_s: float, where: str, source: str, max_counter_lag: int = 5) -> None:
        """The protocol's start-up, with the plant's keep-alive sending :meth:`send_disable`
        every millisecond: the drive answers, reports no fault and is not enabled. One sentence
        (:class:`~exo_cli.errors.ExoError`) naming the step that failed."""

    def arm(self, source: str) -> None:  # noqa: B027 - a protocol with nothing to arm
        """Just before the loop's first tick (the plant's ``start``): what must watch the host
        from now on (CiA 402: the drive's consumer of the host's heartbeat, 1016h). Set-up may
        hold the interpreter for longer than a consumer time (a first compile), which would fault
        a drive that is not even enabled; the trial's ticks send the host's heartbeat themselves."""

    @abstractmethod
    def close(self) -> None:
        """Stop the receive thread and release the bus."""

    # --- host -> drive ----------------------------------------------------------------------
    @abstractmethod
    def send(self, mode: int, velocity_ref_rad_s: float, current_ref_a: float) -> int:
        """Encode and send one command now; its counter, or -1 if nothing was sent."""

    def send_disable(self) -> int:
        """No torque now (mode 0): what the keep-alive sends before the loop and in its rests."""
        return self.send(0, 0.0, 0.0)

    def send_stop(self) -> int:
        """One step of the safety stop (called every tick, then every millisecond by the
        keep-alive, for at least 100 ms): mode 0 unless the protocol says more."""
        return self.send_disable()

    # --- drive -> host ----------------------------------------------------------------------
    @abstractmethod
    def poll(self) -> int:
        """Handle what is waiting on the bus now (never blocks); how many frames."""

    @property
    @abstractmethod
    def reply_in(self) -> bool:
        """The last :meth:`poll` received the whole reply to the last command sent."""

    @abstractmethod
    def take_over(self, timeout_s: float = 0.1) -> bool:
        """The loop receives from now on (:meth:`poll`); the thread stands by."""

    @abstractmethod
    def hand_back(self) -> None:
        """The receive thread receives again."""

    def counter_lag(self, echo: int, at_s: float, inflight_s: float) -> int:
        """Commands sent at least ``inflight_s`` before ``at_s`` that ``echo`` does not cover."""
        c = self.counter
        times = self.send_times
        cutoff = at_s - inflight_s
        steps = 0
        while c != echo and times[c] > cutoff and steps < 255:
            c = (c - 1) & 0xFF
            steps += 1
        return (c - echo) & 0xFF

    def watch(self, now: float) -> int:
        """Fault flags only the protocol can see at ``now`` (a heartbeat missing); 0 here."""
        return 0

    def fault_detail(self) -> str:
        """The protocol's own words for the fault it reports (an EMCY, an axis error), or ''."""
        return ""

    def identity(self) -> dict[str, Any]:
        """What the trial file records of the drive (its protocol and identity)."""
        return {"protocol": self.protocol}

    def stats(self) -> dict[str, Any]:
        return {"sent": self.sent, "send_errors": self.send_errors, **self.received}
