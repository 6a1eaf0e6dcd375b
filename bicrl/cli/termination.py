"""SIGTERM handled as Ctrl-C: batch schedulers and ``timeout`` stop a run the way a user would.

A scheduler's SIGTERM raises :class:`Terminated`, a :class:`KeyboardInterrupt`, at the
point where Ctrl-C's would be raised, so that every handler of Ctrl-C (the chunked
sampler keeping its draws, the checkpoint written on interruption, the deferred renames
of :mod:`bicrl.io.atomic_writes`) handles it too; only the exit status differs
(:data:`EXIT_TERMINATED`, 128 + 15, as a shell reports a process ended by SIGTERM).
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager

__all__ = ["EXIT_INTERRUPTED", "EXIT_TERMINATED", "Terminated", "exit_status_of", "sigterm_as_interrupt"]

EXIT_INTERRUPTED = 130
"""Exit status after Ctrl-C (128 + SIGINT)."""
EXIT_TERMINATED = 143
"""Exit status after SIGTERM (128 + SIGTERM)."""


class Terminated(KeyboardInterrupt):
    """Raised by SIGTERM inside :func:`sigterm_as_interrupt`."""


def exit_status_of(interrupt: BaseException | None) -> int:
    """:data:`EXIT_TERMINATED` for a :class:`Terminated`, :data:`EXIT_INTERRUPTED` for any other interrupt."""
    return EXIT_TERMINATED if isinstance(interrupt, Terminated) else EXIT_INTERRUPTED


def _raise_terminated(signal_number, frame):
    raise Terminated(f"signal {signal_number}")


@contextmanager
def sigterm_as_interrupt():
    """Within the block, SIGTERM raises :class:`Terminated` (the previous handler is restored after).

    Python runs signal handlers in the main thread only; elsewhere the block changes nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
