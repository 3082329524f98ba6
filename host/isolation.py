"""Plant isolation: the plant FMU steps in a child process, its parent watches.

A plant FMU is foreign machine code: it can segfault, abort, call ``exit(0)``, or never return
from a doStep. :func:`run_isolated` forks the current process (which has already checked the
FMU, unzipped it and prepared the recording and the compiled loop, so that the child starts in
a few milliseconds), and the child runs the plant side of the run: it loads the binary, steps
the loop and writes every row into the recording's shared memory or files
(:class:`r4cosim.host.recording.Recording`). The parent meanwhile

- watches the child's heartbeat: ``ctl[CTL_DONE]`` (rows completed) and ``ctl[CTL_PHASE]``
  (what the child is doing); an FMU call (loading, fmi2Instantiate, initialization, a doStep,
  fmi2Terminate) that has not returned after ``step_timeout_s`` is killed (SIGKILL) and named;
- forwards stop requests (SIGINT, SIGTERM, a time limit: ``ctl[CTL_STOP]``, read by the loop
  before every step), and kills a child that does not stop within ``STOP_GRACE_S``;
- names the child's end: the signal of a crash (``SIGSEGV``, ``SIGABRT``...), the exit status of
  a plant that ended the process, or the value the child sent back (a JSON object) when it
  finished normally.

The child ignores SIGINT, SIGTERM and SIGHUP (its parent decides), leads its own process group
(the parent kills the group at the end: a helper process the plant forked goes too, and is never
waited for, although it holds the result pipe), dies with its parent
(``PR_SET_PDEATHSIG``) and leaves with ``os._exit``: none of the parent's atexit handlers (the
unzipped FMU folders are the parent's) runs in it.

This is the mechanism behind ``run(..., isolate=True)``, the public way to run a plant isolated
(what ``r4 run --plant PATH`` and a sweep point do); it can be called from any thread.
"""

import contextlib
import ctypes
import faulthandler
import importlib
import json
import os
import select
import signal
import sys
import time
from dataclasses import dataclass

from r4cosim.host.recording import CTL_DONE, CTL_PHASE

__all__ = ["run_isolated", "ChildEnd", "set_phase", "PHASES", "PH_PYTHON", "PH_LOAD", "PH_PARAMS", "PH_INIT",
           "PH_STEP", "PH_CLOSE", "STOP_GRACE_S"]

# what the plant's process is doing (ctl[CTL_PHASE]); the FMU-call phases are timed
PH_PYTHON, PH_LOAD, PH_PARAMS, PH_INIT, PH_STEP, PH_CLOSE, PH_DONE = range(7)
#: phase -> words for a message ("... while {words}"); {instantiate} etc. filled per FMI version
PHASES = {PH_PYTHON: "preparing the run", PH_LOAD: "loading its binary (dlopen, {instantiate})",
          PH_PARAMS: "setting its parameters", PH_INIT: "initializing", PH_STEP: "in {do_step}",
          PH_CLOSE: "in {terminate} / {free}", PH_DONE: "after the run"}
FMU_CALL_PHASES = (PH_LOAD, PH_PARAMS, PH_INIT, PH_STEP, PH_CLOSE)
#: the child's own work between FMU calls is bounded too (it compiles nothing: its parent did):
#: a child that has not moved for this long is stuck, and killed
PREPARE_TIMEOUT_S = 60.0
#: how long a child has to stop after a stop request before it is killed (its rows are kept)
STOP_GRACE_S = 0.2
#: a pause of the watcher itself longer than this (the process was suspended, the machine
#: starved it) is not counted against the plant
_WATCHER_GAP_S = 1.0


def _compiler_lock():
    """numba's compiler lock: held across the fork, so that the child (whose thread then owns it,
    and may take it again) never waits for a lock another thread held at that instant."""
    try:
        from numba.core.compiler_lock import global_compiler_lock
        return global_compiler_lock
    except ImportError:
        return contextlib.nullcontext()


def set_phase(ctl, phase):
    ctl[CTL_PHASE] = phase


@dataclass
class ChildEnd:
    """How the child ended: ``value`` (what it sent back) or ``error`` (an exception it raised,
    rebuilt), else ``signal`` (name) or ``exit_code``; ``killed`` is "hung" or "stopped" when the
    parent killed it; ``phase`` and ``done`` are the heartbeat's last values."""
    value: dict = None
    error: BaseException = None
    signal: str = None
    exit_code: int = None
    killed: str = None
    phase: int = PH_PYTHON
    done: int = 0
    hung_s: float = 0.0


def _die_with_parent(parent):
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)           # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:                            # the parent died before prctl took effect
        os._exit(1)


def _own_group():
    """The child leads its own process group: whatever the plant forks (a helper process that
    inherits the result pipe) is in it, and the parent kills the group at the end."""
    try:
        os.setpgid(0, 0)
    except OSError:
        pass


def _kill_group(pid):
    """SIGKILL to what is left of the child's process group (helpers the plant forked); called
    while the child is a zombie, so that its id cannot name another group."""
    try:
        if os.getpgid(pid) == pid:
            os.killpg(pid, signal.SIGKILL)
    except OSError:
        pass


def _drain(r, buf):
    """What is in the pipe now, without waiting: once the child has ended, everything it wrote
    is there, and a helper process the plant forked may hold the write end open for ever."""
    os.set_blocking(r, False)
    while True:
        try:
            chunk = os.read(r, 1 << 16)
        except (BlockingIOError, InterruptedError):
            return
        if not chunk:
            return
        buf += chunk


def _ended(pid):
    """True once the child has ended; it stays a zombie (not reaped) until waitpid."""
    try:
        return os.waitid(os.P_PID, pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is not None
    except ChildProcessError:
        return True


def _child(target, w, parent):
    try:
        faulthandler.disable()     # the parent names a crash in one line; no traceback dump here
        for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGTTOU):
            signal.signal(s, signal.SIG_IGN)     # SIGTTOU: a plant may print from its own group
        _own_group()
        _die_with_parent(parent)
        sent = []

        def send(value, key="value"):
            if not sent:
                sent.append(True)
                data = json.dumps({key: value}, default=str).encode()
                while data:
                    data = data[os.write(w, data):]
        try:
            target(send)
        except BaseException as e:  # noqa: BLE001 - every exception goes to the parent
            send({"module": type(e).__module__, "type": type(e).__qualname__, "message": str(e)}, "error")
    finally:
        os._exit(0)


def _rebuild(err):
    """The child's exception as the same class in the parent (RuntimeError if it cannot be)."""
    try:
        cls = getattr(importlib.import_module(err["module"]), err["type"])
        if isinstance(cls, type) and issubclass(cls, BaseException):
            return cls(err["message"])
    except Exception:  # noqa: BLE001
        pass
    return RuntimeError(f"{err['type']}: {err['message']}")


def run_isolated(target, ctl, step_timeout_s=10.0, stop=None, watch=None, poll_s=0.005):
    """Fork; the child calls ``target(send)``, ``send(value)`` sending a JSON-able dict back (at
    most once). The parent waits, calling ``watch()`` every ``poll_s`` (progress, time limits),
    and returns a :class:`ChildEnd`. ``stop`` is a :class:`r4cosim.host.stopping.StopRequests`
    (its requests reach the child through ``ctl``)."""
    for f in (sys.stdout, sys.stderr):
        try:
            f.flush()
        except (OSError, ValueError):
            pass
    parent = os.getpid()
    r, w = os.pipe()
    with _compiler_lock():          # no other thread of ours is compiling while we fork
        pid = os.fork()
        if pid == 0:
            os.close(r)
            _child(target, w, parent)
    os.close(w)
    try:
        os.setpgid(pid, pid)        # also here: no window in which a kill of the group misses it
    except OSError:
        pass
    end = ChildEnd()
    buf = bytearray()
    eof = False
    seen = (int(ctl[CTL_PHASE]), int(ctl[CTL_DONE]))
    t_seen = time.monotonic()
    t_last = t_seen
    t_stop = None
    status = None
    try:
        while True:
            if not eof:
                ready, _, _ = select.select([r], [], [], poll_s)
                if ready:
                    chunk = os.read(r, 1 << 16)
                    if chunk:
                        buf += chunk
                    else:
                        eof = True
            else:
                time.sleep(poll_s)
            if _ended(pid):
                break
            now = time.monotonic()
            if now - t_last > _WATCHER_GAP_S:            # we were not running: neither was the clock for it
                t_seen += now - t_last
                if t_stop is not None:
                    t_stop += now - t_last
            t_last = now
            if watch is not None:
                watch()
            state = (int(ctl[CTL_PHASE]), int(ctl[CTL_DONE]))
            if state != seen:
                seen, t_seen = state, now
            elif end.killed is None and now - t_seen > (step_timeout_s if state[0] in FMU_CALL_PHASES
                                                        else max(step_timeout_s, PREPARE_TIMEOUT_S)):
                end.killed, end.hung_s = "hung", now - t_seen
                os.kill(pid, signal.SIGKILL)
            if stop is not None and stop.requested:
                if t_stop is None:
                    t_stop = now
                elif now - t_stop > STOP_GRACE_S and end.killed is None:
                    end.killed = "stopped"
                    os.kill(pid, signal.SIGKILL)
        if not eof:
            _drain(r, buf)                                 # what the child wrote before it ended
        _kill_group(pid)
        status = os.waitpid(pid, 0)[1]
    except BaseException:
        try:
            os.kill(pid, signal.SIGKILL)
            _kill_group(pid)
            os.waitpid(pid, 0)
        except OSError:
            pass
        raise
    finally:
        os.close(r)
    end.phase, end.done = int(ctl[CTL_PHASE]), int(ctl[CTL_DONE])
    if os.WIFSIGNALED(status):
        end.signal = signal.Signals(os.WTERMSIG(status)).name
    else:
        end.exit_code = os.WEXITSTATUS(status)
    if buf:
        try:
            msg = json.loads(bytes(buf))
        except ValueError:
            msg = {}
        if "value" in msg:
            end.value = msg["value"]
        elif "error" in msg:
            end.error = _rebuild(msg["error"])
    return end
