"""The "compiling" notice: printed once for a compilation that outlasts its delay, never for a cache hit."""

from __future__ import annotations

import io
import time

import jax.monitoring

from bicrl.cli.compile_notice import _ANSWERS, _REQUEST, compiling_notice


def _wait_for(predicate, seconds=5.0):
    deadline = time.monotonic() + seconds
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.01)


def test_a_long_compilation_is_announced_once():
    stream = io.StringIO()
    with compiling_notice("compiling...", delay=0.05, stream=stream):
        jax.monitoring.record_event(_REQUEST)
        _wait_for(lambda: stream.getvalue())
        jax.monitoring.record_event(_REQUEST)  # a second slow one: no second line
        time.sleep(0.2)
        jax.monitoring.record_event(_ANSWERS[1])
    assert stream.getvalue() == "compiling...\n"


def test_cache_hits_are_not_announced():
    stream = io.StringIO()
    with compiling_notice("compiling...", delay=0.2, stream=stream):
        for _ in range(5):
            jax.monitoring.record_event(_REQUEST)
            jax.monitoring.record_event(_ANSWERS[0])
        time.sleep(0.4)
    assert stream.getvalue() == ""


def test_the_notice_waits_for_every_pending_compilation():
    # Two devices' executables compile side by side: one answered, the other still running.
    stream = io.StringIO()
    with compiling_notice("compiling...", delay=0.1, stream=stream):
        jax.monitoring.record_event(_REQUEST)
        jax.monitoring.record_event(_REQUEST)
        jax.monitoring.record_event(_ANSWERS[0])
        _wait_for(lambda: stream.getvalue(), seconds=2.0)
    assert stream.getvalue() == "compiling...\n"


def test_a_real_compilation_outside_the_block_is_not_heard():
    stream = io.StringIO()
    with compiling_notice("compiling...", delay=0.01, stream=stream):
        pass
    jax.monitoring.record_event(_REQUEST)
    time.sleep(0.1)
    assert stream.getvalue() == ""
