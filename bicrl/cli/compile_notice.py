"""A one-line notice on stderr when JAX compiles for longer than a moment.

A command's first run on a problem of a new size compiles the sampler for tens of
seconds, silently; later runs load the programs from the persistent cache
(:mod:`bicrl.compilation_cache`) in a second or two. :func:`compiling_notice` tells the
two apart from JAX's own events: a compilation that uses the cache records
``compile_requests_use_cache`` first and then either ``cache_hits`` (loaded) or, once it
has compiled, ``cache_misses`` (written). A request still unanswered after ``delay``
seconds is a real compilation, and the notice is printed then, once.
"""

from __future__ import annotations

import contextlib
import sys
import threading

__all__ = ["compiling_notice"]

_REQUEST = "/jax/compilation_cache/compile_requests_use_cache"
_ANSWERS = ("/jax/compilation_cache/cache_hits", "/jax/compilation_cache/cache_misses")


@contextlib.contextmanager
def compiling_notice(message: str, delay: float = 2.0, stream=None):
    """Print ``message`` (once) if a compilation inside the block takes longer than ``delay`` seconds.

    Parameters
    ----------
    message : str
        One line, printed as is.
    delay : float
        Seconds a compilation may take before the notice.
    stream : file, optional
        Default ``sys.stderr`` (looked up when printing, so that tests can capture it).
    """
    import jax.monitoring

    lock = threading.Lock()
    # Devices' executables may compile in threads side by side: the notice waits while any is pending.
    state = {"timer": None, "printed": False, "pending": 0}

    def announce():
        with lock:
            if state["printed"] or state["timer"] is None:
                return
            state["printed"] = True
        print(message, file=stream or sys.stderr, flush=True)

    def listener(event: str, **_):
        with lock:
            if state["printed"]:
                return
            if event == _REQUEST:
                state["pending"] += 1
                if state["timer"] is None:
                    state["timer"] = threading.Timer(delay, announce)
                    state["timer"].daemon = True
                    state["timer"].start()
            elif event in _ANSWERS:
                state["pending"] = max(state["pending"] - 1, 0)
                if state["pending"] == 0 and state["timer"] is not None:
                    state["timer"].cancel()
                    state["timer"] = None

    jax.monitoring.register_event_listener(listener)
    try:
        yield
    finally:
        jax.monitoring.unregister_event_listener(listener)
        with lock:
            if state["timer"] is not None:
                state["timer"].cancel()
                state["timer"] = None
