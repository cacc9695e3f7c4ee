"""SIGTERM and SIGINT (Ctrl-C) during a run: a flag that the driver turns into :class:`Terminated`
(SIGTERM) or ``KeyboardInterrupt`` (SIGINT) between chunks.

The handler must not raise: while LAMMPS runs, Python code executes only inside our ctypes
callback (``fix external`` of the affine kinematics), and ctypes prints and swallows an
exception raised there, so the run would go on to "complete" (measured for Ctrl-C before it was
deferred too: a traceback "Exception ignored on calling ctypes callback function", then exit 0).  The driver calls :func:`check`
after every chunk (a chunk is ``numerics.check_every`` steps), which bounds the delay.
"""
from __future__ import annotations

import contextlib
import signal
import threading


class Terminated(SystemExit):
    """SIGTERM arrived (batch systems send it before killing a job)."""


_pending: list[int] = []


def check() -> None:
    """Raise ``KeyboardInterrupt`` (SIGINT) or :class:`Terminated` (SIGTERM) if one arrived since the run started."""
    if signal.SIGINT in _pending:
        raise KeyboardInterrupt
    if _pending:
        raise Terminated(128 + _pending[0])


@contextlib.contextmanager
def sigterm_deferred():
    """Record SIGTERM and SIGINT while a run is going (main thread only); :func:`check` raises them.
    A SIGINT that the process ignores (a background job of a shell) stays ignored."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _pending.clear()

    def handler(signum, frame):
        _pending.append(signum)

    old = signal.signal(signal.SIGTERM, handler)
    old_int = signal.getsignal(signal.SIGINT)
    if old_int is not signal.SIG_IGN:
        signal.signal(signal.SIGINT, handler)
    try:
        yield
        check()     # arrived after the last chunk: the run is still not 'complete'
    finally:
        signal.signal(signal.SIGTERM, old)
        if old_int is not signal.SIG_IGN:
            signal.signal(signal.SIGINT, old_int)
        _pending.clear()
