"""``bicrl infer --task ENV.json:DEMOS.csv ...``: several tasks' files, checked, read and made one problem.

Each ``--task`` names one task's environment and demonstrations. The tasks share their
constraint bits and the penalty (:mod:`bicrl.model.tasks`): by state, when no ENV.json
has ``constraint_on: "feature"`` (then every task needs the same state count, a gridworld
the same rows and cols), or by feature, when every ENV.json has it with the same feature
names. Every file is checked as ``--env`` / ``--demos`` are, before JAX is imported
(:func:`check_task_files`); the tasks' agreement as far as their specs tell, too.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import NamedTuple

from bicrl.cli.options import UsageError

__all__ = ["TaskFiles", "TaskInputs", "check_task_files", "check_task_options", "read_tasks", "task_files", "task_pair"]


class TaskFiles(NamedTuple):
    """One ``--task``: its ENV.json and DEMOS.csv, as given."""

    env: str
    demos: str

    def __str__(self) -> str:
        return f"{self.env}:{self.demos}"


class TaskInputs(NamedTuple):
    """The tasks read: environments and demonstrations in ``--task`` order, and the feature names or None.

    ``feature_names`` is set when the tasks share feature bits (every ENV.json has
    ``constraint_on: "feature"``), None when they share state bits.
    """

    tasks: tuple
    environments: tuple
    demonstrations: tuple
    feature_names: tuple | None


def task_pair(text: str) -> TaskFiles:
    """The argparse type of ``--task``: ``ENV.json:DEMOS.csv`` (split at the last colon)."""
    env, colon, demos = text.rpartition(":")
    if not colon or not env.strip() or not demos.strip():
        raise argparse.ArgumentTypeError(f"must be ENV.json:DEMOS.csv (two files joined by ':'), got {text!r:.80}")
    return TaskFiles(env, demos)


def check_task_options(args) -> None:
    """Refuse ``--task`` beside ``--env``, and ``--demos`` / ``--positions`` without ``--env``.

    (argparse refuses ``--task`` beside ``--demos`` or ``--positions``: they are one group.)

    Raises
    ------
    UsageError
        One line naming the option.
    """
    if args.task is not None and args.env is not None:
        raise UsageError("--task: not with --env (each --task names its own ENV.json:DEMOS.csv)")
    if args.task is None and args.env is None:
        raise UsageError("--env: required with --demos or --positions (or give --task ENV.json:DEMOS.csv)")
    if args.task is not None and args.beta_scale_prior is not None:
        raise UsageError("--beta-scale-prior: not with --task (several tasks share one rationality)")


def task_files(args) -> list:
    """Every ``--task``'s ENV.json (with the transition files it names) and DEMOS.csv as inputs."""
    from bicrl.cli.files import environment_inputs
    from bicrl.io import NamedPath

    inputs = []
    for task in args.task:
        inputs += [NamedPath("--task", each.path, each.what) for each in environment_inputs(task.env)]
        inputs.append(NamedPath("--task", Path(task.demos)))
    return inputs


def check_task_files(tasks) -> list[dict]:
    """Each task's ENV.json spec, every DEMOS.csv checked against its spec, before JAX is imported.

    Gridworld tasks that share state bits must have the same rows and cols (other types'
    sizes are checked once built, :func:`read_tasks`).

    Raises
    ------
    ValueError
        Naming the file (and the field): as ``--env`` / ``--demos`` are refused, or a grid
        whose rows and cols differ from the first task's.
    """
    from bicrl.io import load_environment_spec
    from bicrl.io.demonstrations import check_demonstrations_file, pair_shape_of_spec

    specs = []
    for task in tasks:
        spec = load_environment_spec(task.env)
        check_demonstrations_file(task.demos, spec)
        specs.append(spec)
    if not any(spec.get("constraint_on") == "feature" for spec in specs):
        first = pair_shape_of_spec(specs[0]).grid_shape
        for task, spec in zip(tasks[1:], specs[1:], strict=True):
            grid = pair_shape_of_spec(spec).grid_shape
            if first is not None and None not in first and grid is not None and None not in grid and grid != first:
                raise ValueError(
                    f"{task.env}: rows, cols: a {grid[0]} x {grid[1]} grid, but {tasks[0].env} is {first[0]} x "
                    f"{first[1]} (tasks that share constraint bits by state need one grid)"
                )
    return specs


def read_tasks(tasks, specs) -> TaskInputs:
    """Build every task's environment and read its demonstrations; check that the tasks fit together.

    Raises
    ------
    UsageError or ValueError
        One line naming the file and field: a task with state-action constraints, a mix of
        feature and state bits, feature names that differ, a demonstrator column; the state
        counts, action counts or discounts that :func:`~bicrl.model.tasks.union_of_tasks`
        finds unequal.
    """
    from bicrl.io import environment_from_spec, read_demonstrations
    from bicrl.model.tasks import union_of_tasks

    environments, demonstrations = [], []
    for task, spec in zip(tasks, specs, strict=True):
        environment = environment_from_spec(spec, source=str(task.env), folder=Path(task.env).parent)
        if environment.constrains_state_actions:
            raise UsageError(f'{task.env}: constraint_on: "state_action" is not supported with several tasks')
        pairs = read_demonstrations(task.demos, environment)
        if pairs.demonstrator_names is not None:
            raise UsageError(f"{task.demos}: demonstrator: a demonstrator column is not supported with several tasks")
        environments.append(environment)
        demonstrations.append(pairs)
    by_feature = [environment.constrains_features for environment in environments]
    feature_names = None
    if any(by_feature):
        odd = tasks[by_feature.index(False)] if not all(by_feature) else None
        if odd is not None:
            raise UsageError(
                f'{odd.env}: constraint_on: tasks share bits either by feature (every ENV.json "feature") or by '
                f"state (none), but {tasks[by_feature.index(True)].env} has feature constraints and this not"
            )
        feature_names = environments[0].feature_names
        for task, environment in zip(tasks[1:], environments[1:], strict=True):
            if environment.feature_names != feature_names:
                raise UsageError(
                    f"{task.env}: features: names {list(environment.feature_names)!r:.80} differ from "
                    f"{tasks[0].env}'s {list(feature_names)!r:.80} (tasks share bits by feature name)"
                )
    # The sizes, actions and discounts, checked as the union will be built (one line naming the file).
    union_of_tasks(
        [environment.mdp for environment in environments],
        None if feature_names is None else [environment.features for environment in environments],
        [task.env for task in tasks],
    )
    return TaskInputs(tuple(tasks), tuple(environments), tuple(demonstrations), feature_names)
