"""Checks of the arguments of an active-learning batch (:func:`bicrl.active.active_learning_batch`), on the host."""

from __future__ import annotations

from collections.abc import Sequence

import jax
import numpy as np

from bicrl.model.problem import Problem
from bicrl.samplers.registry import kernel_run_settings
from bicrl.samplers.run_settings import RunSettings, validate_count

__all__ = [
    "check_shared_model",
    "lockstep_settings",
    "validate_count",
    "validate_stopping_rule",
    "validate_truths",
]


def validate_truths(true_constraints, n_experiments: int, n_states: int) -> list:
    """Each experiment's true constraints as a bool mask of shape (S,), or None where it has none."""
    if true_constraints is None:
        return [None] * n_experiments
    if len(true_constraints) != n_experiments:
        raise ValueError(f"true_constraints has {len(true_constraints)} entries for {n_experiments} experiments")
    truths = []
    for index, truth in enumerate(true_constraints):
        if truth is None:
            truths.append(None)
            continue
        mask = np.asarray(truth)
        if mask.shape != (n_states,) or not np.all((mask == 0) | (mask == 1)):
            raise ValueError(f"true_constraints[{index}] must be 0/1 values of shape ({n_states},)")
        truths.append(mask.astype(bool))
    return truths


def check_shared_model(problems) -> None:
    """Refuse anything but a non-empty sequence of Problems with one MDP and one model (beta, priors).

    Raises
    ------
    ValueError
        Naming ``problems`` or the first entry that differs from ``problems[0]``.
    """
    if isinstance(problems, Problem) or not isinstance(problems, Sequence) or len(problems) == 0:
        raise ValueError("problems must be a non-empty sequence of Problem, one per experiment")
    for index, problem in enumerate(problems):
        if not isinstance(problem, Problem):
            raise ValueError(
                f"problems[{index}] must be a Problem (bicrl.model.make_problem), got {type(problem).__name__}"
            )
    first = problems[0]
    for index, problem in enumerate(problems[1:], start=1):
        if not (_same_tree(problem.mdp, first.mdp) and _same_tree(problem.model_kwargs(), first.model_kwargs())):
            raise ValueError(
                f"problems[{index}]: its MDP, beta and priors must be those of problems[0] "
                "(the experiments share one compiled sampler)"
            )


def _same_tree(a, b) -> bool:
    """Whether two pytrees (MDPs, model arguments) have the same structure and equal leaves."""
    if a is b:
        return True
    leaves_a, tree_a = jax.tree.flatten(a)
    leaves_b, tree_b = jax.tree.flatten(b)
    return tree_a == tree_b and all(
        np.shape(x) == np.shape(y) and np.array_equal(np.asarray(x), np.asarray(y))
        for x, y in zip(leaves_a, leaves_b, strict=True)
    )


def lockstep_settings(run_settings, n_experiments: int, sampler: str) -> tuple[int, int, int, list[int]]:
    """The shared draws, warm-up and chains per round and each experiment's seed, from one RunSettings each.

    Parameters
    ----------
    run_settings : sequence of RunSettings
    n_experiments : int
    sampler : str
        The registry's name of the kernel (its defaults fill in None draws and warm-up).

    Returns
    -------
    num_samples, num_warmup : int
        The kernel's defaults where the settings leave them None.
    num_chains : int
        Chains per experiment and round (the same for all experiments).
    seeds : list of int

    Raises
    ------
    ValueError
        Naming ``run_settings`` or its entry: not one per experiment, a warm-up for
        ``gridwalk``, or draws, warm-up or chains that differ between experiments.
    """
    if isinstance(run_settings, RunSettings):
        raise ValueError(f"run_settings must be a sequence of {n_experiments} RunSettings, one per experiment")
    run_settings = list(run_settings)
    if len(run_settings) != n_experiments:
        raise ValueError(f"run_settings has {len(run_settings)} entries for {n_experiments} experiments")
    resolved = []
    for index, settings in enumerate(run_settings):
        if not isinstance(settings, RunSettings):
            raise ValueError(
                f"run_settings[{index}] must be a RunSettings (bicrl.samplers.make_run_settings), "
                f"got {type(settings).__name__}"
            )
        if sampler == "gridwalk" and settings.num_warmup not in (None, 0):
            raise ValueError(
                f"run_settings[{index}]: active learning runs Grid Walk without warm-up (later rounds start "
                f"from the previous round's draws), got num_warmup={settings.num_warmup}"
            )
        resolved.append(kernel_run_settings(sampler, settings))
    first = resolved[0]
    for index, settings in enumerate(resolved):
        for name in ("num_samples", "num_warmup", "num_chains"):
            if getattr(settings, name) != getattr(first, name):
                raise ValueError(
                    f"run_settings[{index}]: {name} {getattr(settings, name)} differs from run_settings[0]'s "
                    f"{getattr(first, name)} (the experiments share one sampler)"
                )
    return first.num_samples, first.num_warmup, first.num_chains, [settings.seed for settings in resolved]


def validate_stopping_rule(min_information, until_confident) -> tuple[float | None, float | None]:
    """Check the stopping thresholds of :func:`bicrl.active.active_learning_batch`; return them as floats.

    Raises
    ------
    ValueError
        Naming ``min_information`` (a finite number >= 0 of nats) or ``until_confident``
        (a number in (0, 0.5)).
    """
    checked = []
    for name, value, valid, what in (
        ("min_information", min_information, lambda x: 0.0 <= x < np.inf, "a finite number of nats >= 0"),
        ("until_confident", until_confident, lambda x: 0.0 < x < 0.5, "a number in (0, 0.5)"),
    ):
        if value is None:
            checked.append(None)
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise ValueError(f"{name} must be {what} or None, got {value!r:.60}")
        if not valid(float(value)):  # also refuses nan
            raise ValueError(f"{name} must be {what} or None, got {value!r:.60}")
        checked.append(float(value))
    return checked[0], checked[1]
