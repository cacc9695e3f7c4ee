"""SIGTERM and SIGINT (Ctrl-C) during a run: a flag that the driver turns into :class:`Terminated`
or KeyboardInterrupt between chunks.

The handler must not raise: while LAMMPS runs, Python code executes only inside our ctypes
callback (``fix external`` of the affine kinematics), and ctypes prints and swallows an
exception raised there, so the run would go on to "complete" (measured for Ctrl-C: a
KeyboardInterrupt in the callback was printed and the run completed).  The driver calls
:func:`check` after every chunk (a chunk is ``numerics.check_every`` steps), which bounds the delay.
"""
from __future__ import annotations

import contextlib
import signal
import threading


class Terminated(SystemExit):
    """SIGTERM arrived (batch systems send it before killing a job)."""


_pending: list[int] = []


def check() -> None:
    """Raise :class:`Terminated` (SIGTERM) or KeyboardInterrupt (SIGINT) if one arrived since the run started."""
    if _pending:
        if _pending[0] == signal.SIGINT:
            raise KeyboardInterrupt
        raise Terminated(128 + _pending[0])


@contextlib.contextmanager
def sigterm_deferred():
    """Record SIGTERM and SIGINT while a run is going (main thread only; a SIGINT that was
    ignored stays ignored); :func:`check` raises them."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _pending.clear()

    def handler(signum, frame):
        _pending.append(signum)

    old = {signal.SIGTERM: signal.signal(signal.SIGTERM, handler)}
    if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
        old[signal.SIGINT] = signal.signal(signal.SIGINT, handler)
    try:
        yield
        check()     # arrived after the last chunk: the run is still not 'complete'
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        _pending.clear()
