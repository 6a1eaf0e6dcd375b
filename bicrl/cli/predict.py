"""``bicrl predict``: the posterior-predictive constraint map of a new layout with the same features.

A posterior over feature constraints (``constraint_on: "feature"``) says which features are
constrained; any layout with the same features then gets, per state, the posterior
probability that the state is constrained: the mean over draws of
``any(features[s] & constraints_draw)`` (:func:`bicrl.model.features.posterior_predictive_constraints`).
"""

from __future__ import annotations

from pathlib import Path

from bicrl.cli.files import check_output_file, environment_inputs
from bicrl.cli.options import HelpFormatter, UsageError

__all__ = ["add_parser", "files", "run"]


def add_parser(commands) -> None:
    """Add ``predict`` to the sub-parsers ``commands``."""
    predict = commands.add_parser(
        "predict",
        help="posterior-predictive constraint map of a new layout with the same features",
        formatter_class=HelpFormatter,
    )
    predict.add_argument(
        "--posterior", required=True, metavar="POSTERIOR.nc", help="of feature constraints, written by bicrl infer"
    )
    predict.add_argument(
        "--env", required=True, metavar="ENV.json", help="the new layout: its features must be the posterior's, by name"
    )
    predict.add_argument("--out", default=None, metavar="MAP.csv", help="also write the map (.csv or .json)")


def files(args):
    """``(outputs, inputs)`` of the command (see :mod:`bicrl.cli.files`)."""
    from bicrl.io import NamedPath

    outputs = [] if args.out is None else [NamedPath("--out", Path(args.out))]
    return outputs, [NamedPath("--posterior", Path(args.posterior)), *environment_inputs(args.env)]


def run(args) -> int:
    """Run ``bicrl predict``; return the exit status."""
    from bicrl.io import read_environment, read_posterior
    from bicrl.io.constraint_maps import CONSTRAINT_MAP_SUFFIXES, write_constraint_map

    out = None
    if args.out is not None:
        out = check_output_file(Path(args.out), "--out")
        if out.suffix.lower() not in CONSTRAINT_MAP_SUFFIXES:
            raise UsageError(f"--out: must end in {' or '.join(CONSTRAINT_MAP_SUFFIXES)}, got {out.name}")
    environment = read_environment(args.env)
    if environment.features is None:
        raise UsageError(f"{args.env}: features: missing (the new layout's state-feature matrix)")
    tree = read_posterior(args.posterior)
    constraints = tree["posterior"]["constraints"]
    if "feature" not in constraints.dims:
        raise UsageError(f"{args.posterior}: posterior/constraints: not feature constraints (dims {constraints.dims})")
    names = [str(name) for name in constraints.coords["feature"].values]
    if list(environment.feature_names) != names:
        raise UsageError(
            f"{args.env}: feature_names: {list(environment.feature_names)} differ from {args.posterior}'s {names}"
        )

    from bicrl.cli.report import format_compact, format_grid, is_large
    from bicrl.model.features import posterior_predictive_constraints

    draws = constraints.transpose("chain", "draw", "feature").values.reshape(-1, len(names))
    probability = posterior_predictive_constraints(environment.features, draws)
    grid_shape = environment.grid_shape
    heading = "Posterior-predictive P(constraint | D)" + (f" ({grid_shape[0]} x {grid_shape[1]})" if grid_shape else "")
    print(f"{args.env}: from {args.posterior} ({draws.shape[0]} draws of {len(names)} features)")
    print()
    if is_large(grid_shape, probability.size):
        print(heading + ", compact:")
        print(format_compact(probability, grid_shape, environment.true_constraints, None))
    else:
        print(heading + ":")
        print(format_grid(probability, grid_shape))
    if out is not None:
        write_constraint_map(out, probability, grid_shape)
        print()
        print(f"Wrote {out}")
    return 0
