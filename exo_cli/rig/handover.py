"""Who receives from a port: its receive thread, or the control loop.

During set-up and after the trial a thread receives (the loop is not running); during the
trial the loop drains the port itself at the start of every tick, so that no other thread of
the process takes the interpreter lock between two ticks. :class:`Handover` is the handshake
between the two; the CAN link and the IMU reader each have one.
"""

from __future__ import annotations

import threading

#: how long a standing-by thread sleeps between two looks (hand_back wakes it at once). Long:
#: every wake-up of another thread of the loop's process takes the interpreter lock, and a thread
#: preempted while it holds it (normal scheduling, a busy machine) makes the SCHED_FIFO loop wait
#: for the lock: measured, the loop's p99.9 lateness grew several-fold over the machine's floor
STANDBY_S = 1.0


class Handover:
    def __init__(self) -> None:
        self._threaded = threading.Event()  #: set: the thread receives; clear: the loop does
        self._threaded.set()
        self._idle = threading.Event()  #: set by the thread once it stands by

    def thread_may_receive(self) -> bool:
        """The thread asks at the top of every pass; False: it stood by (up to STANDBY_S, or until
        :meth:`hand_back`) instead."""
        if not self._threaded.is_set():
            self._idle.set()
            self._threaded.wait(STANDBY_S)
            return False
        self._idle.clear()
        # the loop may have taken over between the check and the clear: ask again
        return self._threaded.is_set()

    def take_over(self, timeout_s: float) -> bool:
        """The loop receives from now on; True once the thread is out of its last receive."""
        self._threaded.clear()
        return self._idle.wait(timeout_s)

    def hand_back(self) -> None:
        """The thread receives again (also: let it see that it must stop)."""
        self._threaded.set()
