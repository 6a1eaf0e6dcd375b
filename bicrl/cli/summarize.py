"""``bicrl summarize``: the summary, posterior-mean map, metrics and verdict of a POSTERIOR.nc."""

from __future__ import annotations

import numpy as np

from bicrl.cli.options import HelpFormatter
from bicrl.cli.report import check_environment_matches, judge_convergence, report

__all__ = ["add_parser", "files", "run"]


def add_parser(commands) -> None:
    """Add ``summarize`` to the sub-parsers ``commands``."""
    summarize = commands.add_parser(
        "summarize", help="summary, posterior-mean map and metrics of a posterior", formatter_class=HelpFormatter
    )
    summarize.add_argument("posterior", metavar="POSTERIOR.nc", help="written by bicrl infer or bicrl demo")
    summarize.add_argument(
        "--env",
        default=None,
        metavar="ENV.json",
        help="adds metrics when it has true constraints (default: those stored in the posterior, if any)",
    )


def files(args):
    """``(outputs, inputs)`` of the command: it only prints."""
    return [], []


def run(args) -> int:
    """Run ``bicrl summarize``; return the exit status."""
    from bicrl.io import grid_shape_of_posterior, read_environment, read_posterior

    environment = read_environment(args.env) if args.env is not None else None
    tree = read_posterior(args.posterior)
    grid_shape = grid_shape_of_posterior(tree)
    truth = None
    if environment is not None:
        check_environment_matches(environment, tree, args.env, args.posterior)
        # Feature constraints are judged by feature (the ENV.json's true_constraints named them).
        feature_bits = "feature" in tree["posterior"]["constraints"].dims
        truth = environment.true_features if feature_bits else environment.true_constraints
        if environment.constrains_state_actions and environment.true_state_actions is not None:
            # State-action constraints are judged by pair, state-major as the bits.
            truth = environment.true_state_actions.reshape(-1)
    elif "constant_data" in tree.children and "true_constraints" in tree["constant_data"].data_vars:
        # The environment stored with the posterior (checked on reading: 0/1 of the constraints' shape).
        truth = np.asarray(tree["constant_data"]["true_constraints"].values).reshape(-1).astype(bool)
    attrs = tree.attrs
    posterior = tree["posterior"]
    print(
        f"{args.posterior}: sampler {attrs.get('sampler', '?')}, {posterior.sizes['chain']} chain(s) x "
        f"{posterior.sizes['draw']} draws, seed {attrs.get('seed', '?')}, bicrl {attrs.get('bicrl_version', '?')}"
    )
    print()
    print(report(tree, grid_shape, truth))
    if posterior.sizes["draw"] > 0:
        print()
        print(judge_convergence(tree, str(args.posterior)))
    if environment is not None and truth is None:
        print()
        print(f"({args.env} has no true_constraints: no metrics)")
    return 0
