"""POLICY.json: a policy planned from a posterior (``bicrl plan``), with its metrics and the policies beside it.

The document (format ``"bicrl-policy/1"``)::

    {"format": "bicrl-policy/1", "posterior": "POSTERIOR.nc", "draws": 800, "chains": 4,
     "horizon": null, "grid_shape": [8, 10],
     "method": "chance_constrained", "risk": 0.05, "lagrange_multiplier": 168.4, "feasible": true,
     "actions": [0, 2, ...], "action_names": ["up", "left", ...], "terminal": [0],
     "metrics": {...}, "comparison": [{"method": "bayes_optimal", "actions": [...], "metrics": {...}}, ...]}

``actions[s]`` is the action id in state ``s`` (row-major on a grid; a terminal state's
entry is 0 and never used); ``action_names`` the same as names where the environment
has them (gridworlds: up, down, left, right), else null. ``metrics`` holds, per start
state (``start_states``), ``expected_return`` and ``violation_probability`` under the
posterior (with ``violation_mcse``), ``nominal_return``, and ``true_return`` and
``true_violation_probability`` where the truth is known (else null), and their means
over the start states in ``mean_over_starts``. ``comparison`` lists every policy planned
(the written one included) in the same form. Numbers that are not finite are null.
"""

from __future__ import annotations

import json
import math
import re

import numpy as np

from bicrl.io.atomic_writes import atomic_write, text_writer

__all__ = ["POLICY_FORMAT", "policy_document", "policy_text", "write_policy"]

POLICY_FORMAT = "bicrl-policy/1"

_METRIC_FIELDS = (
    "expected_return",
    "violation_probability",
    "violation_mcse",
    "nominal_return",
    "true_return",
    "true_violation_probability",
)


def _number(value):
    value = float(value)
    return value if math.isfinite(value) else None


def _numbers(values):
    return None if values is None else [_number(value) for value in np.asarray(values).reshape(-1)]


def _metrics(metrics) -> dict:
    entry = {"start_states": [int(state) for state in metrics.start_states]}
    means = {}
    for field in _METRIC_FIELDS:
        values = getattr(metrics, field)
        entry[field] = _numbers(values)
        if field != "violation_mcse":
            means[field] = None if values is None else _number(np.mean(values))
    entry["mean_over_starts"] = means
    return entry


def _policy_entry(policy, action_names) -> dict:
    actions = [int(action) for action in policy.actions]
    return {
        "method": policy.method,
        "risk": None if policy.risk is None else _number(policy.risk),
        "lagrange_multiplier": None if policy.lagrange_multiplier is None else _number(policy.lagrange_multiplier),
        "feasible": policy.feasible,
        "actions": actions,
        "action_names": None if action_names is None else [action_names[action] for action in actions],
        "metrics": _metrics(policy.metrics),
    }


def policy_document(chosen, policies, *, posterior, draws, environment, horizon=None, action_names=None) -> dict:
    """The POLICY.json object of ``chosen`` with the comparison ``policies`` (see the module docstring).

    Parameters
    ----------
    chosen : PlannedPolicy
        The policy written (:class:`bicrl.analysis.planning.PlannedPolicy`).
    policies : dict of PlannedPolicy
        Every policy planned, ``chosen`` included.
    posterior : str or Path
        The posterior file planned from.
    draws : PosteriorDraws
        The draws used.
    environment : Environment
    horizon : int, optional
    action_names : sequence of str, optional
        The name of each action id.
    """
    grid_shape = environment.grid_shape
    return {
        "format": POLICY_FORMAT,
        "posterior": str(posterior),
        "draws": int(np.asarray(draws.penalty).size),
        "chains": int(draws.n_chains),
        "horizon": None if horizon is None else int(horizon),
        "grid_shape": None if grid_shape is None else [int(size) for size in grid_shape],
        **_policy_entry(chosen, action_names),
        "terminal": [int(state) for state in np.flatnonzero(np.asarray(environment.mdp.terminal))],
        "comparison": [_policy_entry(policy, action_names) for policy in policies.values()],
    }


# An array holding no array or object: written on one line.
_FLAT_ARRAY = re.compile(r"\[\s+([^\[\]{}]*?)\s+\]")


def policy_text(document: dict) -> str:
    """``document`` as JSON text (strict: no NaN), one line per array of numbers or names, a final newline."""
    text = json.dumps(document, indent=1, allow_nan=False)
    return _FLAT_ARRAY.sub(lambda match: "[" + " ".join(match.group(1).split()) + "]", text) + "\n"


def write_policy(path, document: dict):
    """Write POLICY.json atomically."""
    return atomic_write(path, text_writer(policy_text(document)))
