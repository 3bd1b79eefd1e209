"""Process lifecycle: SIGINT, SIGTERM and SIGHUP stop a run cleanly; workers die with their parent.

``install()`` (the CLI and every grid worker) makes the three signals raise ``Interrupted``,
a BaseException like KeyboardInterrupt. Inside ``deferred()`` (the training loop) a signal
only sets a flag and ``check()`` raises at the next step boundary, so a run stops between
two env steps and its last snapshot stays the resume point. The CLI turns ``Interrupted``
into one line and exit status 128 + the signal number (130, 143, 129).
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time
from contextlib import contextmanager

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
PR_SET_PDEATHSIG = 1

_state = {"defer": 0, "pending": None, "exit": False}


class Interrupted(BaseException):
    """A stop signal arrived; ``where`` says how far the run got (for the message)."""

    def __init__(self, signum: int, where: str = ""):
        self.signum, self.where = int(signum), where
        super().__init__(f"{signal.Signals(signum).name}{' at ' + where if where else ''}")

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


def _handler(signum, frame):
    if _state["defer"]:
        _state["pending"] = signum
    elif _state["exit"]:
        os._exit(128 + signum)
    else:
        raise Interrupted(signum)


def install(exit_outside_deferred: bool = False) -> dict:
    """Handle the stop signals (those not ignored, e.g. by nohup); main thread only.
    Returns the previous handlers (for ``restore``).

    ``exit_outside_deferred`` (grid workers): a signal outside ``deferred()`` (idle, or
    between runs) exits the process at once instead of raising."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    _state["exit"] = exit_outside_deferred
    _state["pending"] = None
    old = {}
    for sig in STOP_SIGNALS:
        if signal.getsignal(sig) is not signal.SIG_IGN:
            old[sig] = signal.signal(sig, _handler)
    return old


def restore(old: dict) -> None:
    for sig, handler in old.items():
        signal.signal(sig, handler)


@contextmanager
def deferred():
    """Within this block a stop signal waits for ``check()``."""
    _state["defer"] += 1
    try:
        yield
    finally:
        _state["defer"] -= 1


def check(where=lambda: "") -> None:
    """Raise ``Interrupted`` if a stop signal arrived (``where()`` describes the point)."""
    signum = _state["pending"]
    if signum is not None:
        _state["pending"] = None
        raise Interrupted(signum, where())


def die_with_parent(parent: int, sig: int = signal.SIGTERM) -> None:
    """Get ``sig`` when the parent process ``parent`` dies: prctl(PR_SET_PDEATHSIG) on
    Linux, and on every platform a thread that checks the parent once a second. A worker
    that the signal does not stop within two minutes exits anyway."""
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
        except (OSError, AttributeError):
            pass

    def watch():
        while os.getppid() == parent:
            time.sleep(1.0)
        os.kill(os.getpid(), sig)
        time.sleep(120.0)
        os._exit(128 + int(sig))

    threading.Thread(target=watch, name="die-with-parent", daemon=True).start()


def parent_alive(parent: int) -> bool:
    return os.getppid() == parent
