"""What the figures read from a posterior file: its groups, checked against its states, and its verdict.

A POSTERIOR.nc's ``posterior`` group is validated on reading
(:mod:`bicrl.io.posterior_checks`); the groups the figures also read (``observed_data``,
``constant_data``, ``posterior_predictive``) are checked here, where they are used: a
state id outside the posterior's states or a per-state variable of the wrong size is a
ValueError naming the group and variable. A group the file lacks (a file written before it
was stored) gives None, and the figure leaves out what needs it.
"""

from __future__ import annotations

import textwrap

import numpy as np

from bicrl.model.bicrl_model import CONSTRAINTS_SITE

__all__ = [
    "NOT_CONVERGED_COLOR",
    "checked_states",
    "never_approached_states",
    "n_states",
    "observed_pairs",
    "per_state",
    "run_label",
    "set_title",
    "true_constraints",
    "variable",
    "verdict_text",
]

NOT_CONVERGED_COLOR = "darkred"
_TITLE_CHARACTERS_PER_INCH = 10  # of an 11-point title line, before it is wrapped


def variable(tree, group: str, name: str):
    """``tree[group][name]`` as a numpy array, None where the group or the variable is absent.

    A coordinate is found as well: in a tabular posterior's ``observed_data`` the pairs'
    ``state`` (dim ``pair``) shares its name with the visits' dim ``state``, and xarray
    keeps it as a coordinate, not a data variable.
    """
    if group not in tree.children or name not in tree[group].variables:
        return None
    return np.asarray(tree[group][name].values)


def n_states(tree) -> int:
    """The number of states of the posterior's constraints."""
    return int(np.prod(tree["posterior"][CONSTRAINTS_SITE].shape[2:]))


def checked_states(values, name: str, n_states: int) -> np.ndarray:
    """Integer state ids in ``[0, n_states)``, flattened; a ValueError naming ``name`` otherwise."""
    values = np.asarray(values)
    if values.size and not np.issubdtype(values.dtype, np.integer):
        raise ValueError(f"{name}: dtype {values.dtype}, expected integer state ids")
    values = values.astype(np.int64).reshape(-1)
    bad = (values < 0) | (values >= n_states)
    if np.any(bad):
        raise ValueError(f"{name}: holds {int(values[bad][0])}, outside the {n_states} states [0, {n_states})")
    return values


def per_state(tree, group: str, name: str, n_states: int):
    """A per-state variable of ``group`` flattened to shape (S,) (row-major), None if absent.

    Raises
    ------
    ValueError
        ``"<group>/<name>: ..."`` if it does not hold one value per state.
    """
    values = variable(tree, group, name)
    if values is None:
        return None
    if values.size != n_states:
        raise ValueError(f"{group}/{name}: has {values.size} values, but the posterior has {n_states} states")
    return values.reshape(-1)


def true_constraints(tree, n_states: int):
    """``constant_data.true_constraints`` as a bool array (S,), None when the truth is unknown."""
    truth = per_state(tree, "constant_data", "true_constraints", n_states)
    return None if truth is None else truth.astype(bool)


def observed_pairs(tree, n_states: int):
    """``(state, trajectory)`` of the demonstrated pairs (N,) each, None without ``observed_data``."""
    state = variable(tree, "observed_data", "state")
    if state is None:
        return None
    state = checked_states(state, "observed_data/state", n_states)
    trajectory = variable(tree, "observed_data", "trajectory")
    if trajectory is None or trajectory.shape != state.shape:
        trajectory = np.zeros_like(state)  # pairs of unknown trajectories: one line through them all
    return state, trajectory.astype(np.int64)


def never_approached_states(tree) -> np.ndarray | None:
    """The states no demonstrated state can step into: the data say (almost) nothing about them.

    A demonstrated pair ``(s, a)`` informs the likelihood about the constraint of every
    state that one of ``s``'s actions can lead to (the demonstrator took ``a`` rather than
    the step into it). A state that is neither demonstrated nor such a successor enters the
    Boltzmann likelihood only through the values of states further away, so its posterior
    is close to its prior: its posterior mean is the prior's guess, not evidence.

    Parameters
    ----------
    tree : xarray.DataTree
        With ``observed_data.state`` and ``constant_data``'s ``next_state`` and
        ``transition_probability``, shape (S, A, K).

    Returns
    -------
    numpy.ndarray, shape (S,), bool, or None
        True where never approached (row-major for grids); None when the file lacks the
        demonstrations or the transitions.

    Raises
    ------
    ValueError
        Naming the group and variable, if a state id lies outside the posterior's states
        or the transitions' shape does not match them.
    """
    size = n_states(tree)
    pairs = observed_pairs(tree, size)
    next_state = variable(tree, "constant_data", "next_state")
    probability = variable(tree, "constant_data", "transition_probability")
    if pairs is None or next_state is None or probability is None:
        return None
    if next_state.ndim != 3 or next_state.shape[0] != size or probability.shape != next_state.shape:
        raise ValueError(
            f"constant_data/next_state: shape {next_state.shape} (transition_probability {probability.shape}), "
            f"expected (S, A, K) with S = {size}"
        )
    successors = checked_states(next_state, "constant_data/next_state", size).reshape(next_state.shape)
    visited = np.unique(pairs[0])
    approached = np.zeros(size, dtype=bool)
    approached[visited] = True
    approached[successors[visited][probability[visited] > 0]] = True
    return ~approached


def verdict_text(tree) -> str:
    """The convergence verdict in one line: the one stored in the file's attributes.

    ``bicrl infer`` and ``bicrl demo`` store it (``convergence``, ``convergence_max_rhat``,
    ..., :meth:`bicrl.analysis.convergence.Convergence.as_attributes`); a tree without it
    is judged here by :func:`bicrl.analysis.convergence.convergence`.
    """
    attrs = tree.attrs
    if "convergence" not in attrs:
        from bicrl.analysis.convergence import convergence

        attrs = {**attrs, **convergence(tree).as_attributes()}
    posterior = tree["posterior"]
    numbers = (
        f"worst R-hat {float(attrs.get('convergence_max_rhat', np.nan)):.3f}, smallest bulk/tail ESS "
        f"{float(attrs.get('convergence_min_ess_bulk', np.nan)):.0f}/"
        f"{float(attrs.get('convergence_min_ess_tail', np.nan)):.0f} over "
        f"{posterior.sizes['chain']} chain(s) x {posterior.sizes['draw']} draws"
    )
    if str(attrs["convergence"]) == "converged":
        return f"Converged: {numbers}"
    cause = str(attrs.get("convergence_cause", "")).strip() or numbers
    remedy = str(attrs.get("convergence_remedy", "")).strip()
    return f"NOT converged: {cause}" + (f". Remedy: {remedy}" if remedy else "")


def run_label(tree) -> str:
    """``"<sampler>, <chains> chain(s) x <draws> draws"`` of a posterior."""
    posterior = tree["posterior"]
    sampler = tree.attrs.get("sampler", "unknown sampler")
    return f"{sampler}, {posterior.sizes['chain']} chain(s) x {posterior.sizes['draw']} draws"


def set_title(figure, tree, what: str) -> None:
    """Title ``figure`` with ``what`` and the verdict below it (dark red when not converged)."""
    verdict = verdict_text(tree)
    width = int(figure.get_size_inches()[0] * _TITLE_CHARACTERS_PER_INCH)
    lines = [what, *textwrap.wrap(verdict, width)]
    color = "black" if verdict.startswith("Converged") else NOT_CONVERGED_COLOR
    figure.suptitle("\n".join(lines), fontsize=11, color=color)
