"""What stops a station whatever it waits on: the stop signals and a sample's deadline.

A station spends its time in three kinds of places: its own work (the half's step, the
records, the checks), waits (the clock exchange, the sleep before a release) and the
device's calls (``open``, ``prepare``, ``read``, ``command``, ``hold``, ``advance``,
``close``), which may block for as long as the device likes.

- :class:`StopFlag`: SIGINT and SIGTERM set it; the station looks at it between
  samples (a sample in progress is finished). Inside :meth:`StopFlag.waiting` (a
  device call, a wait) the signal raises :class:`Interrupted` at once instead, so a
  call blocked in Python (a socket read, a sleep) ends there.
- :class:`Deadline`: a one-shot timer (``SIGALRM``, ``setitimer``) armed for each sample
  at its deadline plus ``live.max_lateness``; when it fires the station is that far
  behind real time (a device call that did not return, or a machine too busy) and
  :class:`Late` is raised where it runs.

Both need the main thread (Python runs signal handlers there only); elsewhere they do
nothing and the caller handles signals. A call blocked in native code that never lets
the interpreter run (a driver's C call that holds the GIL) cannot be ended from inside
the process: SIGKILL is then the way, and the device's own watchdog its safe state.
"""

import signal
import threading
from contextlib import contextmanager

__all__ = ["StopFlag", "Interrupted", "Late", "Deadline"]


class Interrupted(BaseException):
    """A stop signal arrived while the station waited (a device call, the clock)."""

    def __init__(self, signum):
        super().__init__(f"interrupted by signal {int(signum)}")
        self.signal = int(signum)


class Late(BaseException):
    """A sample's deadline plus ``live.max_lateness`` passed before it ended."""


class StopFlag:
    """A flag set by SIGINT / SIGTERM, checked once per sample.

    Inside :meth:`waiting` the signal raises :class:`Interrupted` (also right on entry
    when it came before).
    """

    def __init__(self):
        self.signal = None
        self.wait_depth = 0

    def __call__(self, signum, frame):
        self.signal = signum
        if self.wait_depth:
            raise Interrupted(signum)

    def __bool__(self):
        return self.signal is not None

    def install(self):
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                signal.signal(s, self)
        return self

    @contextmanager
    def waiting(self):
        """A region the stop signals end at once (raising :class:`Interrupted`)."""
        if self.signal is not None:
            raise Interrupted(self.signal)
        self.wait_depth += 1
        try:
            yield
        finally:
            self.wait_depth -= 1


@contextmanager
def waiting(stop):
    """:meth:`StopFlag.waiting` when ``stop`` is a :class:`StopFlag`, else nothing."""
    if isinstance(stop, StopFlag):
        with stop.waiting():
            yield
    else:
        yield


class Deadline:
    """A one-shot timer that raises :class:`Late` in the main thread when it fires.

    ``arm(seconds)`` (re)arms it, ``disarm()`` stops it; :meth:`install` puts the
    ``SIGALRM`` handler in place and returns whether it could (main thread only); a
    deadline not installed arms nothing.
    """

    def __init__(self):
        self.installed = False
        self._before = None

    def _fire(self, signum, frame):
        raise Late()

    def install(self):
        if threading.current_thread() is not threading.main_thread():
            return False
        self._before = signal.signal(signal.SIGALRM, self._fire)
        self.installed = True
        return True

    def arm(self, seconds):
        if self.installed:
            signal.setitimer(signal.ITIMER_REAL, max(float(seconds), 1e-6))

    def disarm(self):
        if self.installed:
            signal.setitimer(signal.ITIMER_REAL, 0.0)

    def uninstall(self):
        if self.installed:
            self.disarm()
            signal.signal(signal.SIGALRM, self._before or signal.SIG_DFL)
            self.installed = False
