"""An expert who is a person: the answers are pairs they write into a CSV file (``bicrl active --expert-file``).

The file has DEMOS.csv's columns (header ``row,col,action`` on a gridworld or
``state,action``, an optional ``trajectory`` column that is read and checked but not used:
each query's answers become one trajectory of the output, as a simulated expert's do). Its
pairs are a pool of answers by state, used in file order: a query for ``n`` actions at
state ``s`` takes the next ``n`` pairs at ``s`` that no earlier query took.

With ``ask=True`` (``bicrl active --ask``) a query the pool cannot answer is put to the
person: :func:`answer_file_expert` announces the state, then polls the file until it has
grown by enough pairs at that state, or until ``timeout`` seconds have passed. The file is
read only once it has stopped changing for one poll interval (a person's editor or a
script may still be writing it), it is validated in full at every read
(:func:`bicrl.io.read_demonstrations`: one-line errors naming the file and the line), and
the pairs read before must still be its first pairs: answers are appended, never edited.
The file is never written. Because the answers stay in the file and a run's randomness
comes from its seed, running the same command again after a timeout replays the rounds
answered so far and asks again where it stopped.
"""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from bicrl.active.experts import Expert
from bicrl.io.demonstrations import read_demonstrations

__all__ = ["DEFAULT_ASK_TIMEOUT", "DEFAULT_POLL_INTERVAL", "answer_file_expert", "describe_state"]

DEFAULT_ASK_TIMEOUT = 600.0
"""Seconds ``--ask`` waits for the answers of one query."""
DEFAULT_POLL_INTERVAL = 0.5
"""Seconds between two looks at the file (and how long it must stay unchanged to be read)."""


def describe_state(state: int, environment) -> str:
    """``"row 1, col 2 (state 5)"`` on a gridworld, ``"state 5"`` otherwise."""
    if environment.grid_shape is None:
        return f"state {state}"
    row, col = divmod(int(state), environment.grid_shape[1])
    return f"row {row}, col {col} (state {state})"


def _answer_line(state: int, environment) -> str:
    """The line a person appends for one answer at ``state``: ``"1,2,ACTION"`` or ``"5,ACTION"``."""
    if environment.grid_shape is None:
        return f"{state},ACTION"
    row, col = divmod(int(state), environment.grid_shape[1])
    return f"{row},{col},ACTION"


def _signature(path: Path):
    """What tells that the file changed: (size, modification time in ns), None while it does not exist."""
    try:
        status = os.stat(path)
    except FileNotFoundError:
        return None
    return (status.st_size, status.st_mtime_ns)


def answer_file_expert(
    path,
    environment,
    *,
    ask: bool = False,
    timeout: float = DEFAULT_ASK_TIMEOUT,
    poll_interval: float = DEFAULT_POLL_INTERVAL,
    announce: Callable[[str], None] | None = None,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> Expert:
    """An expert whose answers a person writes into ``path`` (see the module docstring).

    Parameters
    ----------
    path : str or Path
        The answers, in DEMOS.csv format. Without ``ask`` it must hold every answer the run
        needs; with ``ask`` it may be missing, empty or a header alone at first.
    environment : Environment
        The environment the pairs belong to (ids are checked against it).
    ask : bool
        Put a query the file cannot answer to the person and wait for the file to grow.
    timeout : float
        Seconds to wait for one query's answers (> 0).
    poll_interval : float
        Seconds between two looks at the file (> 0).
    announce : callable, optional
        ``announce(message)`` shows the request to the person (default: print and flush).
    clock, sleep
        The time source and the wait (replaced in tests).

    Returns
    -------
    callable
        ``expert(state, n, rng_key) -> ndarray (n,) of int`` (``rng_key`` unused: a person
        answers).

    Raises
    ------
    ValueError
        Here, for a bad ``timeout`` or ``poll_interval``; from the expert, ``"<path>: ..."``
        for a file that does not read as DEMOS.csv for ``environment``, pairs read before
        that changed, too few answers at the state without ``ask``, or no answers within
        ``timeout`` with it.
    """
    path = Path(path)
    for name, value in (("timeout", timeout), ("poll_interval", poll_interval)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < float("inf"):
            raise ValueError(f"{name} must be a finite number of seconds > 0, got {value!r:.60}")
    announce = announce or functools.partial(print, flush=True)
    n_states = environment.mdp.n_states
    # The pairs read so far and the file's signature when read ("unread" before the first read).
    pool = {"states": np.zeros(0, np.int64), "actions": np.zeros(0, np.int64), "signature": "unread"}
    used = np.zeros(n_states, np.int64)  # answers each state has given so far
    n_queries = [0]

    def load(signature) -> None:
        # A file about to be written may hold no pair yet; one that should hold the answers may not.
        pairs = read_demonstrations(path, environment, allow_no_pairs=ask)
        states = np.zeros(0, np.int64) if pairs is None else np.asarray(pairs.state, np.int64)
        actions = np.zeros(0, np.int64) if pairs is None else np.asarray(pairs.action, np.int64)
        known = pool["states"].size
        if states.size < known or not (
            np.array_equal(states[:known], pool["states"]) and np.array_equal(actions[:known], pool["actions"])
        ):
            raise ValueError(
                f"{path}: its first {known} pairs changed since they were read: append answers, "
                "never edit or remove them"
            )
        pool.update(states=states, actions=actions, signature=signature)

    def unused(state: int) -> np.ndarray:
        return pool["actions"][pool["states"] == state][used[state] :]

    def expert(state, n, rng_key):
        del rng_key  # a person answers
        state, n = int(state), int(n)
        n_queries[0] += 1
        signature = _signature(path)
        if signature != pool["signature"] and (signature is not None or not ask):
            load(signature)  # without --ask a missing file fails here, naming it
        if unused(state).size < n and ask:
            have = unused(state).size
            announce(
                f"Query {n_queries[0]}: demonstrate {n - have} more action(s) at {describe_state(state, environment)}: "
                f"append {n - have} line(s) '{_answer_line(state, environment)}' to {path} "
                f"(actions 0-{environment.mdp.n_actions - 1}); waiting up to {timeout:g} s"
            )
            deadline = clock() + timeout
            seen = signature
            while unused(state).size < n:
                if clock() >= deadline:
                    raise ValueError(
                        f"{path}: no {n} answers at {describe_state(state, environment)} after {timeout:g} s "
                        "(--ask-timeout); the answers written so far stay in the file: run the same command "
                        "again to resume"
                    )
                sleep(poll_interval)
                now = _signature(path)
                # Read only a file that changed since the last read and then held still for one interval.
                if now is not None and now != pool["signature"] and now == seen:
                    load(now)
                seen = now
        answers = unused(state)
        if answers.size < n:
            raise ValueError(
                f"{path}: {describe_state(state, environment)}: {answers.size} unused answer(s), {n} needed "
                "(add them to the file, or let bicrl active --ask wait for them)"
            )
        used[state] += n
        return answers[:n].copy()

    return expert
