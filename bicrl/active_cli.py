"""``bicrl active``: active constraint learning (Algorithm 2) from the command line.

:mod:`bicrl.cli` parses the options and the priors and hands over here. Files written
into ``--out DIR``, all-or-nothing (:func:`bicrl.io.atomic_writes.atomic_write_all`) and only
once every round has run, so a failed or interrupted run leaves earlier outputs as they
were:

``rounds.csv``
    One row per round (0 = the initial data): the queried state, the number of pairs, TPR,
    FPR and FNR of the MAP and of the top-m states by posterior mean, the summed posterior
    variance, the MAP and mean penalty, the round's wall time.
``queries.csv``
    The expert's answers, one pair per row with its query round (``round,row,col,action``
    for gridworlds, ``round,state,action`` otherwise); ``--replay`` reads it back.
``demonstrations.csv``
    The initial pairs followed by the queried ones (query round ``q`` as trajectory
    ``max(initial ids) + q``), in DEMOS.csv format: ``bicrl infer`` replays the last round.
``posterior.nc``
    The last round's posterior, as ``bicrl infer`` writes it.
"""

from __future__ import annotations

import csv
import io
import os
import time
from pathlib import Path

import numpy as np

__all__ = [
    "OUTPUT_FILES",
    "queries_text",
    "read_queries",
    "rounds_text",
    "run_active_command",
    "write_queries",
    "write_rounds",
]

OUTPUT_FILES = ("rounds.csv", "queries.csv", "demonstrations.csv", "posterior.nc")

_ROUND_COLUMNS = (
    "n_pairs",
    "map_tpr",
    "map_fpr",
    "map_fnr",
    "top_m_tpr",
    "top_m_fpr",
    "top_m_fnr",
    "variance_sum",
    "map_penalty",
    "penalty_mean",
    "wall_time_s",
)


def _csv_text(rows) -> str:
    buffer = io.StringIO(newline="")
    csv.writer(buffer, lineterminator="\n").writerows(rows)
    return buffer.getvalue()


def _write_text(path: Path, text: str) -> Path:
    from bicrl.io import atomic_write
    from bicrl.io.atomic_writes import text_writer

    return atomic_write(path, text_writer(text))


def _state_columns(states, environment) -> tuple[list[str], list[list[int]]]:
    """``row,col`` for gridworlds (``-1,-1`` for no state), ``state`` otherwise."""
    states = np.asarray(states, dtype=np.int64)
    if environment.grid_shape is None:
        return ["state"], [[int(state)] for state in states]
    cols = environment.grid_shape[1]
    cells = [list(divmod(int(state), cols)) if state >= 0 else [-1, -1] for state in states]
    return ["row", "col"], cells


def write_rounds(path, metrics, environment) -> Path:
    """Write ``rounds.csv`` (:func:`rounds_text`) atomically."""
    return _write_text(Path(path), rounds_text(metrics, environment))


def rounds_text(metrics, environment) -> str:
    """``rounds.csv``: one row per round of :class:`~bicrl.active.RoundMetrics`."""
    names, cells = _state_columns(metrics.queried_state, environment)
    header = ["round", *(f"queried_{name}" for name in names), *_ROUND_COLUMNS]
    values = [
        metrics.n_pairs,
        metrics.map_tpr,
        metrics.map_fpr,
        metrics.map_fnr,
        metrics.top_m_tpr,
        metrics.top_m_fpr,
        metrics.top_m_fnr,
        metrics.variance_sum,
        metrics.map_penalty,
        metrics.penalty_mean,
        metrics.wall_time,
    ]
    rows = [header]
    for index, round_ in enumerate(metrics.round):
        numbers = [int(values[0][index]), *(repr(float(column[index])) for column in values[1:])]
        rows.append([int(round_), *cells[index], *numbers])
    return _csv_text(rows)


def write_queries(path, queries, environment) -> Path:
    """Write ``queries.csv`` (:func:`queries_text`) atomically."""
    return _write_text(Path(path), queries_text(queries, environment))


def queries_text(queries, environment) -> str:
    """``queries.csv``: ``round,row,col,action`` (gridworlds) or ``round,state,action``."""
    names, cells = _state_columns(queries.state, environment)
    rows = [["round", *names, "action"]]
    for round_, cell, action in zip(queries.round, cells, queries.action, strict=True):
        rows.append([int(round_), *cell, int(action)])
    return _csv_text(rows)


def read_queries(path, environment):
    """Read ``queries.csv`` back as a :class:`~bicrl.active.QueryRecord`.

    Raises
    ------
    ValueError
        ``"<path>: line <n>: <what is wrong>"`` on a wrong header, a non-integer cell, an id
        out of range or rounds out of order.
    """
    from bicrl.active import QueryRecord
    from bicrl.io.bounded_reads import read_utf8_text

    path = Path(path)
    lines = [line for line in csv.reader(io.StringIO(read_utf8_text(path), newline=""))]
    grid = environment.grid_shape is not None
    header = ["round", "row", "col", "action"] if grid else ["round", "state", "action"]
    if not lines or [cell.strip() for cell in lines[0]] != header:
        raise ValueError(f"{path}: line 1: the header must be {','.join(header)}")
    mdp = environment.mdp
    rounds, states, actions = [], [], []
    for number, fields in enumerate(lines[1:], start=2):
        if not fields or all(not field.strip() for field in fields):
            continue
        if len(fields) != len(header):
            raise ValueError(f"{path}: line {number}: expected {len(header)} cells, got {len(fields)}")
        try:
            values = [int(field) for field in fields]
        except ValueError:
            raise ValueError(f"{path}: line {number}: every cell must be an integer") from None
        if grid:
            rows, cols = environment.grid_shape
            if not (0 <= values[1] < rows and 0 <= values[2] < cols):
                raise ValueError(f"{path}: line {number}: cell [{values[1]}, {values[2]}] is off the grid")
            state = values[1] * cols + values[2]
        else:
            state = values[1]
            if not 0 <= state < mdp.n_states:
                raise ValueError(f"{path}: line {number}: state {state} out of range [0, {mdp.n_states})")
        if not 0 <= values[-1] < mdp.n_actions:
            raise ValueError(f"{path}: line {number}: action {values[-1]} out of range [0, {mdp.n_actions})")
        if values[0] < 1 or (rounds and values[0] < rounds[-1]):
            raise ValueError(f"{path}: line {number}: rounds must be >= 1 and in increasing order")
        rounds.append(values[0])
        states.append(state)
        actions.append(values[-1])
    return QueryRecord(np.asarray(rounds, np.int64), np.asarray(states, np.int64), np.asarray(actions, np.int64))


def _prepare_out(out: Path) -> Path:
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out: {out} exists and is not a directory")
    if not out.exists() and not out.parent.is_dir():
        raise ValueError(f"--out: folder {out.parent} does not exist")
    return out


def _format_rounds(metrics, environment) -> str:
    names, cells = _state_columns(metrics.queried_state, environment)
    lines = [
        f"{'round':>5}  {'queried':>8}  {'pairs':>5}   MAP: TPR   FPR   FNR   top-m: TPR   FPR   FNR  "
        f"{'sum var':>7}  {'time s':>6}"
    ]
    for index, round_ in enumerate(metrics.round):
        cell = "-" if metrics.queried_state[index] < 0 else ",".join(str(value) for value in cells[index])
        lines.append(
            f"{int(round_):>5}  {cell:>8}  {int(metrics.n_pairs[index]):>5}  "
            f"{metrics.map_tpr[index]:9.2f} {metrics.map_fpr[index]:5.2f} {metrics.map_fnr[index]:5.2f}  "
            f"{metrics.top_m_tpr[index]:11.2f} {metrics.top_m_fpr[index]:5.2f} {metrics.top_m_fnr[index]:5.2f}  "
            f"{metrics.variance_sum[index]:7.2f}  {metrics.wall_time[index]:6.2f}"
        )
    return "\n".join(lines)


def run_active_command(args, penalty_prior, constraint_prior) -> int:
    """Run ``bicrl active`` with parsed ``args`` and priors; return the exit status.

    Raises
    ------
    ValueError
        ``"<file or option>: <what is wrong>"``, before anything is compiled.
    """
    from bicrl.io import read_demonstrations, read_environment

    out = _prepare_out(Path(args.out))
    environment = read_environment(args.env)
    demonstrations = read_demonstrations(args.demos, environment)
    truth = environment.true_constraints
    if args.replay is not None:
        queries = read_queries(args.replay, environment)
    elif truth is None or environment.true_penalty is None:
        missing = "true_constraints" if truth is None else "true_penalty"
        raise ValueError(f"{args.env}: {missing}: needed to simulate the expert (add it, or answer with --replay)")
    if not np.any(~np.asarray(environment.mdp.terminal)):
        raise ValueError(f"{args.env}: every state is terminal, there is no state to query")

    import numpyro  # noqa: F401  # before arviz (see the project's API notes)

    from bicrl.active import (
        active_learning,
        boltzmann_expert,
        final_posterior_datatree,
        replay_expert,
    )
    from bicrl.io import demonstrations_text, posterior_attributes, posterior_writer
    from bicrl.io.atomic_writes import atomic_write_all, text_writer

    expert_beta = args.beta if args.expert_beta is None else args.expert_beta
    if args.replay is not None:
        expert = replay_expert(queries)
    else:
        expert = boltzmann_expert(environment.mdp, truth, environment.true_penalty, expert_beta)
    out.mkdir(exist_ok=True)
    if not os.access(out, os.W_OK | os.X_OK):
        raise ValueError(f"--out: folder {out} is not writable")

    started = time.perf_counter()
    result = active_learning(
        environment.mdp,
        demonstrations,
        expert,
        n_queries=args.queries,
        pairs_per_query=args.per_query,
        strategy=args.strategy,
        seed=args.seed,
        true_constraints=truth,
        num_samples=args.steps,
        beta=args.beta,
        penalty_prior=penalty_prior,
        constraint_prior=constraint_prior,
        flip_ratio=args.flip_ratio,
        step_size=args.step_size,
        init=args.init,
    )
    elapsed = time.perf_counter() - started
    settings = {
        "flip_ratio": args.flip_ratio,
        "step_size": args.step_size,
        "init": args.init,
        "steps": args.steps,
        "warmup": 0,
        "chains": 1,
        "beta": args.beta,
        "penalty_prior": args.penalty_prior,
        "constraint_prior": args.constraint_prior,
    }
    extra = {
        "command": "bicrl active",
        "environment": str(args.env),
        "demonstrations": str(args.demos),
        "strategy": args.strategy,
        "queries": args.queries,
        "per_query": args.per_query,
        "expert": f"replay of {args.replay}" if args.replay is not None else f"simulated Boltzmann, beta {expert_beta}",
    }
    attrs = posterior_attributes(
        sampler="gridwalk",
        settings=settings,
        seed=args.seed,
        grid_shape=environment.grid_shape,
        n_states=environment.mdp.n_states,
        extra=extra,
    )
    tree = final_posterior_datatree(result, environment.grid_shape, attrs)
    writers = {
        "rounds.csv": text_writer(rounds_text(result.metrics, environment)),
        "queries.csv": text_writer(queries_text(result.queries, environment)),
        "demonstrations.csv": text_writer(demonstrations_text(result.demonstrations, environment)),
        "posterior.nc": posterior_writer(tree),
    }
    atomic_write_all([(out / name, writers[name]) for name in OUTPUT_FILES])

    n_true = "?" if truth is None else int(np.sum(truth))
    print(
        f"Active learning ({args.strategy}): {args.queries} queries x {args.per_query} pairs, "
        f"Grid Walk {args.steps} steps per round, seed {args.seed}; top-m with m = {n_true}"
    )
    print(_format_rounds(result.metrics, environment))
    print(f"Wall time: {elapsed:.2f} s (compilation included)")
    print(f"Wrote {', '.join(str(out / name) for name in OUTPUT_FILES)}")
    return 0
