"""Stop requests of a run: SIGINT, SIGTERM, SIGHUP (a closed terminal or ssh session) and a wall-clock limit, each honoured before the next
0.1 ms step (the compiled loop reads ``ctl[CTL_STOP]`` before every step, and returns to Python
at least every 10 ms of wall time), never by an exception in the middle of the recording.
"""

import atexit
import ctypes
import os
import signal
import threading
import time

from r4cosim.host.loop import CTL_STOP

__all__ = ["StopRequests", "SaveAbandoned", "NoGuard", "ExitGuard", "SIGNAL_EXIT_CODES", "STOP_SIGNALS"]

#: exit codes of ``r4`` after a signal (128 + its number, as a shell reports it)
SIGNAL_EXIT_CODES = {"SIGINT": 130, "SIGTERM": 143, "SIGHUP": 129}
#: the signals a run catches (each a stop request, as SIGTERM)
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class SaveAbandoned(BaseException):
    """Raised by a signal handler in the CSV's writing (see StopRequests.saving): the second stop
    request during a save gives up the slow file; the others are whole."""


class StopRequests:
    """While active (``with``), SIGINT, SIGTERM and SIGHUP set ``ctl[CTL_STOP]`` and are noted in
    ``signal`` instead of raising; :meth:`check_time` does the same when ``time_limit_s`` of
    wall time has passed. Handlers are installed only in the main thread (a worker thread's
    run has no signals to catch); the previous handlers come back on exit.

    ``cause`` is None, ``"interrupted"`` or ``"time_limit"`` (the first request wins).

    **During the save** (:meth:`saving`): the first signal prints one line on stderr (what is
    being saved, where) and the save goes on; the second gives up the CSV when it is being
    written, or as soon as it would be (:meth:`csv_guard`), the faster files being whole.
    ``signals`` counts the signals received.
    """

    def __init__(self, ctl, time_limit_s=None):
        self.ctl = ctl
        self.time_limit_s = time_limit_s
        self.signal = None
        self.cause = None
        self.signals = 0
        self.t0 = time.monotonic()
        self._old = {}
        self._saving = None         # the line to print at a signal during the save
        self._in_csv = False
        self._announce = False
        self.announced = False
        self.give_up_csv = None     # why the CSV was given up (set at the second signal)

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
        name = signal.Signals(signum).name
        self.signals += 1
        if self.cause is None:
            self.cause = "interrupted"
            self.signal = name
        self.ctl[CTL_STOP] = 1
        if self._saving is None:
            return
        if self._announce and not self.announced:
            self.say(f"r4: stopping ({name}): {self._saving}")
        if self.signals >= 2 and self.give_up_csv is None:
            self.give_up_csv = f"given up at a second stop request ({name})"
            if self._in_csv:
                raise SaveAbandoned(self.give_up_csv)

    def say(self, line):
        """One line on stderr, now (os.write: safe inside a signal handler, unbuffered)."""
        self.announced = True
        try:
            os.write(2, (line + "\n").encode())
        except OSError:
            pass

    def saving(self, what, announce=True):
        """From now on the run is saving ``what`` (e.g. "saving 656592 rows to D ..."), printed at
        the first signal when ``announce`` (a long save) and not printed yet."""
        self._saving = what
        self._announce = announce

    def csv_guard(self):
        return _CsvGuard(self)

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


class _CsvGuard:
    """Around the CSV's writing (``enter`` / ``leave``): a second stop request gives it up,
    raising SaveAbandoned in it, or in ``enter`` when the request came earlier in the save."""

    def __init__(self, stop):
        self.stop = stop

    def enter(self):
        self.stop._in_csv = True
        if self.stop.give_up_csv is not None:
            raise SaveAbandoned(self.stop.give_up_csv)

    def leave(self):
        self.stop._in_csv = False


class NoGuard:
    """A CSV guard that never gives up (a save outside a run)."""

    def enter(self):
        pass

    def leave(self):
        pass


# ---------------------------------------------------------------------- a plant's exit() in process
_libc = None
_exit_hook = None               # the one ctypes callback (kept alive for the process's life)
_armed = {}                     # token -> (pid, ctl, where the rows are): the runs stepping in process


def _on_plant_exit(token, status):
    """Runs inside the C library's exit() while a run steps in process: the plant ended the
    process. One line, then _exit(3) (EXIT_STOPPED), never the exit status the plant chose."""
    entry = _armed.get(token)
    if entry is None or entry[0] != os.getpid():     # disarmed, or a forked child's copy
        return
    _, ctl, where = entry
    from r4cosim.host.recording import CTL_DONE, CTL_NPRE
    k, n_pre = int(ctl[CTL_DONE]), int(ctl[CTL_NPRE])
    line = (f"r4: error: run stopped: the plant FMU ended the process (exit status {status}) at "
            f"t = {(k - n_pre) * 1e-4:.4f} s; {k} rows {where} (run it isolated, --isolate, for a saved result)\n")
    try:
        os.write(2, line.encode())
    finally:
        os._exit(3)


@atexit.register
def _disarm_all():
    """At the interpreter's exit (a daemon thread may still step in process): no hook may run
    once the interpreter is gone."""
    while _armed:
        token, _ = _armed.popitem()
        if _libc is not None:
            _libc[1](token)


class ExitGuard:
    """While active (``with``), a plant that calls the C library's ``exit()`` in this process
    (a run in process, ``--no-isolate``) ends it with one line on stderr and exit status 3
    instead of the status it chose (``exit(0)`` would read as success).

    The hook is registered with ``__cxa_atexit`` under a handle of its own and removed by
    ``__cxa_finalize`` of that handle on exit from the ``with``: nothing of it is left for the
    interpreter's own exit. Without glibc's symbols it does nothing."""

    def __init__(self, ctl, where):
        self.ctl, self.where = ctl, where
        self._token = None

    def __enter__(self):
        global _libc, _exit_hook
        try:
            if _libc is None:
                # getattr: a double-underscore name in a class body would be mangled
                libc = ctypes.CDLL(None)
                reg, fin = getattr(libc, "__cxa_atexit"), getattr(libc, "__cxa_finalize")
                reg.argtypes, reg.restype = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p], ctypes.c_int
                fin.argtypes, fin.restype = [ctypes.c_void_p], None
                _libc = (reg, fin)
                _exit_hook = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int)(_on_plant_exit)
            buf = ctypes.create_string_buffer(1)      # a unique address: the registration's handle
            token = ctypes.addressof(buf)
            _armed[token] = (os.getpid(), self.ctl, self.where)
            if _libc[0](ctypes.cast(_exit_hook, ctypes.c_void_p), token, token) != 0:
                del _armed[token]
                return self
            self._token, self._buf = token, buf
        except (OSError, AttributeError):
            pass
        return self

    def __exit__(self, *exc):
        if self._token is not None:
            _armed.pop(self._token, None)
            _libc[1](self._token)         # runs the hook (disarmed: it returns) and removes it
            self._token = self._buf = None
        self.ctl = None                               # let go of the recording's mapping
