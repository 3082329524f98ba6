"""Stop requests of a run: SIGINT, SIGTERM, SIGHUP (a closed terminal or ssh session) and a wall-clock limit, each honoured before the next
0.1 ms step (the compiled loop reads ``ctl[CTL_STOP]`` before every step, and returns to Python
at least every 10 ms of wall time), never by an exception in the middle of the recording.
"""

import signal
import threading
import time

from r4cosim.host.loop import CTL_STOP

__all__ = ["StopRequests", "SIGNAL_EXIT_CODES", "STOP_SIGNALS"]

#: exit codes of ``r4`` after a signal (128 + its number, as a shell reports it)
SIGNAL_EXIT_CODES = {"SIGINT": 130, "SIGTERM": 143, "SIGHUP": 129}
#: the signals a run catches (each a stop request, as SIGTERM)
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class StopRequests:
    """While active (``with``), SIGINT, SIGTERM and SIGHUP set ``ctl[CTL_STOP]`` and are noted in
    ``signal`` instead of raising; :meth:`check_time` does the same when ``time_limit_s`` of
    wall time has passed. Handlers are installed only in the main thread (a worker thread's
    run has no signals to catch); the previous handlers come back on exit.

    ``cause`` is None, ``"interrupted"`` or ``"time_limit"`` (the first request wins).
    """

    def __init__(self, ctl, time_limit_s=None):
        self.ctl = ctl
        self.time_limit_s = time_limit_s
        self.signal = None
        self.cause = None
        self.t0 = time.monotonic()
        self._old = {}

    def __enter__(self):
        self.t0 = time.monotonic()
        if threading.current_thread() is threading.main_thread():
            for s in STOP_SIGNALS:
                try:
                    if s == signal.SIGHUP and signal.getsignal(s) == signal.SIG_IGN:
                        continue              # nohup: a hangup is not a stop request
                    self._old[s] = signal.signal(s, self._handler)
                except (ValueError, OSError):     # not the main interpreter
                    pass
        return self

    def _handler(self, signum, frame):
        if self.cause is None:
            self.cause = "interrupted"
            self.signal = signal.Signals(signum).name
        self.ctl[CTL_STOP] = 1

    def request(self, cause):
        if self.cause is None:
            self.cause = cause
        self.ctl[CTL_STOP] = 1

    def check_time(self):
        if self.time_limit_s is not None and time.monotonic() - self.t0 > self.time_limit_s:
            self.request("time_limit")

    @property
    def requested(self):
        return self.cause is not None

    def __exit__(self, *exc):
        self.ctl = self.ctl.copy()       # let go of the recording's mapping
        for s, old in self._old.items():
            try:
                signal.signal(s, old)
            except (ValueError, OSError, TypeError):
                pass
        self._old = {}
