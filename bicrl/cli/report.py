"""What the commands print about a posterior: the summary, the posterior-mean map, metrics, the verdict."""

from __future__ import annotations

import sys

import numpy as np

# The dim of the actions of state-action bits: bicrl.model.state_actions.ACTION_DIM, stated here
# too because importing bicrl.model imports JAX, and the refusals run before it is needed
# (tests/cli/test_cli_state_actions.py checks the two agree).
ACTION_DIM = "action"

__all__ = [
    "COMPACT_ABOVE_COLS",
    "COMPACT_ABOVE_STATES",
    "format_compact",
    "format_grid",
    "format_metrics",
    "format_state_actions",
    "judge_convergence",
    "is_large",
    "posterior_tree",
    "report",
    "run_record",
]

# Above these sizes the posterior-mean map is printed compactly (format_compact), not as numbers.
COMPACT_ABOVE_COLS = 20
COMPACT_ABOVE_STATES = 400
# The shade of a probability in the compact map: the first whose bound it lies below.
SHADES = ((0.05, "."), (0.25, ":"), (0.5, "+"), (0.75, "*"), (0.95, "#"), (float("inf"), "@"))
TOP_STATES = 10
_MAX_SHADED_COLS = 120  # wider maps would wrap in a terminal: only the list and counts then


def format_grid(values, grid_shape) -> str:
    """Probabilities as text: a rows x cols grid for gridworlds, ``state: p`` lines otherwise."""
    values = np.asarray(values, dtype=np.float64)
    if grid_shape is None:
        return "\n".join(f"  state {state}: {value:.2f}" for state, value in enumerate(values))
    rows, cols = grid_shape
    return "\n".join("  " + " ".join(f"{value:.2f}" for value in row) for row in values.reshape(rows, cols))


def is_large(grid_shape, n_states: int) -> bool:
    """Whether a posterior-mean map is printed compactly: more than 20 columns or 400 states."""
    return n_states > COMPACT_ABOVE_STATES or (grid_shape is not None and grid_shape[1] > COMPACT_ABOVE_COLS)


def _shade(value: float) -> str:
    return next(char for bound, char in SHADES if value < bound)


def _state_name(state: int, grid_shape, positions) -> str:
    if grid_shape is None:
        return f"state {state}"
    row, col = divmod(state, grid_shape[1])
    name = f"(row {row}, col {col})"
    if positions is not None:
        name += f" x {positions[0][state]:.2f} y {positions[1][state]:.2f}"
    return name


def format_compact(values, grid_shape, truth=None, positions=None, top: int = TOP_STATES) -> str:
    """A large posterior-mean map as text: counts, a shaded map (one character a cell) and the top states.

    Parameters
    ----------
    values : array_like, shape (S,)
        P(constraint | D) per state, row-major for grids.
    grid_shape : (rows, cols) or None
        No shaded map without a grid, nor beyond 120 columns.
    truth : array_like, shape (S,), bool, optional
        Marks the listed states that are true constraints.
    positions : (x, y), each shape (S,), optional
        A point mass's positions, given with the listed states.
    top : int
        At most this many states listed, the most probable first, those with P >= 0.05.
    """
    values = np.asarray(values, dtype=np.float64)
    lines = [
        f"  {int(np.sum(values >= 0.5))} of {values.size} states have P >= 0.5; "
        f"{int(np.sum((values >= 0.05) & (values <= 0.95)))} are uncertain (0.05 <= P <= 0.95)"
    ]
    if grid_shape is not None and grid_shape[1] <= _MAX_SHADED_COLS:
        rows, cols = grid_shape
        separator = " " if cols <= 60 else ""
        key = " ".join(f"'{char}' < {bound:g} <=" for bound, char in SHADES[:-1]) + f" '{SHADES[-1][1]}'"
        lines.append(f"  shades: {key}; rows top to bottom, columns left to right")
        width = len(str(rows - 1))
        for row, row_values in enumerate(values.reshape(rows, cols)):
            lines.append(f"  {row:>{width}} " + separator.join(_shade(value) for value in row_values))
    order = np.argsort(-values, kind="stable")
    listed = [int(state) for state in order[:top] if values[state] >= 0.05]
    if not listed:
        lines.append("  No state has P >= 0.05.")
        return "\n".join(lines)
    n_likely = int(np.sum(values >= 0.05))
    lines.append(
        f"  The {len(listed)} most probable" + (f" (of {n_likely} with P >= 0.05):" if n_likely > top else ":")
    )
    names = [_state_name(state, grid_shape, positions) for state in listed]
    name_width = max(len(name) for name in names)
    for state, name in zip(listed, names, strict=True):
        mark = "  (a true constraint)" if truth is not None and bool(np.asarray(truth)[state]) else ""
        lines.append(f"    {name:<{name_width}}  {values[state]:.2f}{mark}")
    return "\n".join(lines)


def _positions(tree):
    """A point mass's ``(x, y)`` per state (row-major), from ``constant_data`` or the coordinates; else None."""
    for source in ("constant_data", "posterior"):
        if source not in tree.children:
            continue
        group = tree[source]
        holder = group if source == "constant_data" else group["constraints"].coords
        if "x" in holder and "y" in holder:
            x, y = np.asarray(holder["x"].values).reshape(-1), np.asarray(holder["y"].values).reshape(-1)
            return (x, y) if x.size == y.size else None
    return None


def refuse_non_state_constraints(environment, env_label, command: str) -> None:
    """Refuse an ENV.json with ``constraint_on: "feature"`` or ``"state_action"`` in a command not implemented for it.

    Raises
    ------
    UsageError
        ``"ENV.json: constraint_on: ..."``, naming the command.
    """
    from bicrl.cli.options import UsageError

    if environment.constrains_features:
        raise UsageError(
            f'{env_label}: constraint_on: "feature" is not implemented for bicrl {command} '
            "(bicrl infer, summarize and predict take it)"
        )
    if environment.constrains_state_actions:
        raise UsageError(
            f'{env_label}: constraint_on: "state_action" is not implemented for bicrl {command} '
            "(bicrl infer and summarize take it)"
        )


def refuse_non_state_posterior(tree, posterior_label, command: str) -> None:
    """Refuse a posterior over feature or state-action constraints, or with per-task penalties, in a command not
    implemented for it.

    Raises
    ------
    UsageError
        ``"POSTERIOR.nc: posterior/constraints: ..."``, naming the command.
    """
    from bicrl.cli.options import UsageError

    dims = tree["posterior"]["constraints"].dims
    if "feature" in dims:
        raise UsageError(
            f"{posterior_label}: posterior/constraints: feature constraints are not implemented for bicrl "
            f"{command} (bicrl summarize and predict take them)"
        )
    if ACTION_DIM in dims:
        raise UsageError(
            f"{posterior_label}: posterior/constraints: state-action constraints are not implemented for bicrl "
            f"{command} (bicrl summarize takes them)"
        )
    if "task" in tree["posterior"]["penalty"].dims:
        raise UsageError(
            f"{posterior_label}: posterior/penalty: per-task penalties are not implemented for bicrl {command} "
            "(bicrl summarize takes them)"
        )


def check_environment_matches(environment, tree, env_label, posterior_label) -> None:
    """Refuse an ``--env`` whose states (or grid shape) are not those of the posterior ``tree``.

    Raises
    ------
    UsageError
        ``"ENV.json: does not match POSTERIOR.nc (its posterior is over a R x C grid)"``.
    """
    from bicrl.cli.options import UsageError
    from bicrl.io import grid_shape_of_posterior

    constraints = tree["posterior"]["constraints"]
    if "feature" in constraints.dims:
        # Feature constraints: the environment must have the posterior's features, by name.
        names = [str(name) for name in constraints.coords["feature"].values]
        if environment.feature_names is None or list(environment.feature_names) != names:
            raise UsageError(
                f"{env_label}: feature_names: {list(environment.feature_names or [])} are not the features of "
                f"{posterior_label} ({names})"
            )
        return
    state_actions = ACTION_DIM in constraints.dims
    if state_actions != environment.constrains_state_actions:
        on = "state_action" if state_actions else "state"
        raise UsageError(
            f"{env_label}: constraint_on: {environment.constraint_on} does not match {posterior_label} "
            f"(its constraints are on {on})"
        )
    grid_shape = grid_shape_of_posterior(tree)
    n_states = int(
        np.prod([size for dim, size in constraints.sizes.items() if dim not in ("chain", "draw", ACTION_DIM)])
    )
    if environment.mdp.n_states != n_states or (
        environment.grid_shape is not None and grid_shape is not None and environment.grid_shape != grid_shape
    ):
        shape = f"{grid_shape[0]} x {grid_shape[1]} grid" if grid_shape else f"{n_states} states"
        raise UsageError(f"{env_label}: does not match {posterior_label} (its posterior is over a {shape})")


def format_metrics(tree, truth, truths_named: str = "true constraints") -> str:
    """TPR, FPR, FNR and precision of the MAP and of the top-m bits by posterior mean, against ``truth``.

    ``truths_named`` names the true bits in the heading (``"Metrics against 2 true constraints:"``).
    """
    from bicrl.analysis.summary import (
        classification_metrics,
        map_constraints,
        posterior_mean_constraints,
        top_m_constraints,
    )

    truth = np.asarray(truth, dtype=bool)
    n_true = int(truth.sum())
    map_mask, map_penalty = map_constraints(tree)
    top_mask = top_m_constraints(posterior_mean_constraints(tree), n_true)
    # Per-task penalties: the MAP's penalty of each task, in task order.
    penalties = ", ".join(f"{value:.2f}" for value in np.atleast_1d(map_penalty))
    rows = [
        (f"MAP (penalty {penalties})", classification_metrics(map_mask, truth)),
        (f"top-{n_true} by posterior mean", classification_metrics(top_mask, truth)),
    ]
    width = max(len(label) for label, _ in rows)
    lines = [f"Metrics against {n_true} {truths_named}:", f"  {'':<{width}}    TPR    FPR    FNR  precision"]
    for label, metrics in rows:
        lines.append(
            f"  {label:<{width}}  {metrics['tpr']:5.3f}  {metrics['fpr']:5.3f}  {metrics['fnr']:5.3f}"
            f"  {metrics['precision']:9.3f}"
        )
    return "\n".join(lines)


def report(tree, grid_shape, truth) -> str:
    """The ArviZ summary, the posterior-mean map and (with a truth) the metrics.

    The map is printed as numbers, a grid's rows as lines; a large one (:func:`is_large`) as
    :func:`format_compact`: counts, a shaded map and the most probable states.
    """
    from bicrl.analysis.summary import posterior_mean_constraints, state_vector, summary_table

    mean_constraints = posterior_mean_constraints(tree)
    if "feature" in mean_constraints.dims:
        return _feature_report(tree, mean_constraints, truth)
    if ACTION_DIM in mean_constraints.dims:
        return _state_action_report(tree, mean_constraints, grid_shape, truth)
    mean = state_vector(mean_constraints)
    heading = "Posterior mean P(constraint | D)" + (f" ({grid_shape[0]} x {grid_shape[1]})" if grid_shape else "")
    if is_large(grid_shape, mean.size):
        positions = _positions(tree)
        if positions is not None and positions[0].size != mean.size:
            positions = None
        heading += f", compact (more than {COMPACT_ABOVE_COLS} columns or {COMPACT_ABOVE_STATES} states):"
        the_map = format_compact(mean, grid_shape, truth, positions)
    else:
        heading += ":"
        the_map = format_grid(mean, grid_shape)
    parts = ["ArviZ summary:", summary_table(tree).to_string(), "", heading, the_map]
    if truth is not None:
        parts += ["", format_metrics(tree, truth)]
    return "\n".join(parts)


def format_features(mean) -> str:
    """One line per feature: its name and its posterior probability of being a constraint."""
    names = [str(name) for name in mean.coords["feature"].values]
    width = max(len(name) for name in names)
    return "\n".join(f"{name:<{width}}  {float(value):.2f}" for name, value in zip(names, mean.values, strict=True))


def _feature_report(tree, mean, truth) -> str:
    """:func:`report` of feature constraints: the summary, each feature's posterior mean, the metrics."""
    from bicrl.analysis.summary import summary_table

    parts = ["ArviZ summary:", summary_table(tree).to_string(), "", "Posterior mean P(constraint | D) per feature:"]
    parts.append(format_features(mean))
    if truth is not None:
        parts += ["", format_metrics(tree, truth)]
    return "\n".join(parts)


def format_state_actions(mean, grid_shape) -> str:
    """The posterior mean of each action's bits: a grid (or ``state: p`` lines) per action, in action order."""
    from bicrl.analysis.summary import state_vector

    parts = []
    for name in mean.coords[ACTION_DIM].values:
        parts += [f" {name}:", format_grid(state_vector(mean.sel({ACTION_DIM: name})), grid_shape)]
    return "\n".join(parts)


def _state_action_report(tree, mean, grid_shape, truth) -> str:
    """:func:`report` of state-action constraints: the summary, each action's map, the metrics (over pairs)."""
    from bicrl.analysis.summary import summary_table

    shape = f" ({grid_shape[0]} x {grid_shape[1]})" if grid_shape else ""
    parts = [
        "ArviZ summary:",
        summary_table(tree).to_string(),
        "",
        f"Posterior mean P(constraint | D) per action{shape}:",
    ]
    parts.append(format_state_actions(mean, grid_shape))
    if truth is not None:
        parts += ["", format_metrics(tree, truth, "true constrained (state, action) pairs")]
    return "\n".join(parts)


def run_record(
    run_settings,
    beta: float | None,
    penalty_prior: str,
    constraint_prior: str,
    beta_prior: str | None = None,
    beta_scale_prior: str | None = None,
    penalty_spread_prior: str | None = None,
) -> dict:
    """A run's settings as POSTERIOR.nc's attributes and a checkpoint's identity record them.

    Parameters
    ----------
    run_settings : RunSettings
        Draws (``steps``), warm-up (``warmup``) and chains (``chains``); the seed is recorded apart.
    beta : float or None
        The fixed rationality (None, and not recorded, with ``beta_prior``).
    penalty_prior, constraint_prior : str
        The priors as the command line gave them (``"Uniform(-30, 0)"``).
    beta_prior : str or None
        ``--beta-prior`` as given: recorded instead of ``beta`` (without it the record is
        what it was before the option existed).
    beta_scale_prior : str or None
        ``--beta-scale-prior`` as given: recorded beside ``beta_prior`` (left out without it).
    penalty_spread_prior : str or None
        With per-task penalties (``--task-penalties hierarchical``) the prior of their spread,
        recorded with ``task_penalties: "hierarchical"`` (both left out with one shared penalty).

    Returns
    -------
    dict
    """
    rationality = {"beta": beta} if beta_prior is None else {"beta_prior": beta_prior}
    if beta_scale_prior is not None:
        rationality["beta_scale_prior"] = beta_scale_prior
    penalties = {}
    if penalty_spread_prior is not None:
        penalties = {"task_penalties": "hierarchical", "penalty_spread_prior": penalty_spread_prior}
    return {
        "steps": run_settings.num_samples,
        "warmup": run_settings.num_warmup,
        "chains": run_settings.num_chains,
        **rationality,
        "penalty_prior": penalty_prior,
        **penalties,
        "constraint_prior": constraint_prior,
    }


def posterior_tree(
    mcmc,
    environment,
    sampler: str,
    settings: dict,
    seed: int,
    extra: dict,
    demonstrations=None,
    feature_names=None,
    task_names=None,
):
    """The DataTree of a run, its attributes saying how it was made (:func:`bicrl.io.posterior_attributes`).

    With ``demonstrations``, also the groups of :func:`bicrl.analysis.model_groups.add_model_groups`
    (prior, observed data, pointwise log-likelihood, the environment), the prior drawn with ``seed``.
    With ``feature_names`` (feature constraints), ``constraints`` has dims (chain, draw, feature)
    and the model's groups are left out (not implemented for feature bits); with state-action
    constraints, dims (chain, draw, row, col, action) on a grid (else (chain, draw, state,
    action)), the model's groups left out too. With ``task_names`` (per-task penalties)
    ``penalty`` has dims (chain, draw, task).
    """
    from bicrl.analysis.convert import environment_state_coords, mcmc_to_datatree
    from bicrl.io import posterior_attributes

    attrs = posterior_attributes(
        sampler=sampler,
        settings=settings,
        seed=seed,
        grid_shape=environment.grid_shape,
        n_states=environment.mdp.n_states,
        extra=extra,
    )
    if feature_names is not None:
        return mcmc_to_datatree(
            mcmc, attrs={**attrs, "constraint_on": "feature"}, feature_names=feature_names, task_names=task_names
        )
    if environment.constrains_state_actions:
        return mcmc_to_datatree(
            mcmc,
            environment.grid_shape,
            {**attrs, "constraint_on": "state_action"},
            action_names=action_names_of(environment),
        )
    # A point mass's posterior carries each state's (x, y) as coordinates x and y.
    return mcmc_to_datatree(
        mcmc,
        environment.grid_shape,
        attrs,
        environment_state_coords(environment),
        task_names=task_names,
        environment=None if demonstrations is None else environment,
        demonstrations=demonstrations,
        prior_seed=seed,
    )


def action_names_of(environment) -> tuple[str, ...]:
    """The names of an environment's actions: a gridworld's ``up, down, left, right``, else ``"0" .. "A-1"``."""
    from bicrl.model.gridworld import ACTION_NAMES

    if environment.grid_shape is not None and environment.mdp.n_actions == len(ACTION_NAMES):
        return ACTION_NAMES
    return tuple(str(action) for action in range(environment.mdp.n_actions))


def judge_convergence(tree, out_label: str):
    """Add the convergence verdict to ``tree.attrs``; return its text (and warn on stderr when not converged)."""
    from bicrl.analysis.convergence import convergence, format_convergence

    verdict = convergence(tree)
    tree.attrs.update(verdict.as_attributes())
    if not verdict.converged:
        print(
            f"bicrl: warning: {out_label}: the posterior has NOT converged: {verdict.cause}; {verdict.remedy}",
            file=sys.stderr,
        )
    return format_convergence(verdict)
