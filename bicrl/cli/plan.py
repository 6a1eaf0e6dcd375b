"""``bicrl plan``: a safe policy from a POSTERIOR.nc, Bayes-optimal or chance-constrained, into POLICY.json.

The policies and what is guaranteed of them: :mod:`bicrl.analysis.planning`; the file:
:mod:`bicrl.io.policy`. The MDP, its starts and the truth come from the posterior's
``constant_data`` group (or ``--env``). POLICY.json and the plot are written together or
not at all, under the lock of POLICY.json (:mod:`bicrl.io.output_lock`).
"""

from __future__ import annotations

from pathlib import Path

from bicrl.cli.files import check_output_file, environment_inputs
from bicrl.cli.options import HelpFormatter, UsageError, integer_at_least, probability
from bicrl.cli.report import refuse_non_state_posterior
from bicrl.samplers.source_signatures import module_constant

__all__ = ["PLOT_SUFFIXES", "add_parser", "files", "run"]

DEFAULT_PLANNING_DRAWS = module_constant("bicrl.analysis.posterior_draws", "DEFAULT_PLANNING_DRAWS")
PLOT_SUFFIXES = (".png", ".pdf", ".svg")


def add_parser(commands) -> None:
    """Add ``plan`` to the sub-parsers ``commands``."""
    plan = commands.add_parser(
        "plan",
        help="a safe policy from a posterior: Bayes-optimal, or chance-constrained with --risk",
        formatter_class=HelpFormatter,
    )
    plan.add_argument("--posterior", required=True, metavar="POSTERIOR.nc", help="written by bicrl infer or bicrl demo")
    plan.add_argument("--out", required=True, metavar="POLICY.json", help="output file")
    plan.add_argument(
        "--risk",
        type=probability,
        default=None,
        metavar="DELTA",
        help="write the chance-constrained policy, whose posterior probability of entering a constraint state is at "
        "most DELTA from every start (default: the Bayes-optimal policy, value iteration on the posterior-mean reward)",
    )
    plan.add_argument(
        "--env",
        default=None,
        metavar="ENV.json",
        help="the environment (default: the one stored in the posterior)",
    )
    plan.add_argument(
        "--draws",
        type=integer_at_least(1),
        default=DEFAULT_PLANNING_DRAWS,
        metavar="N",
        help="posterior draws to plan and evaluate with, evenly thinned in every chain",
    )
    plan.add_argument(
        "--horizon",
        type=integer_at_least(0),
        default=None,
        metavar="H",
        help="count entries into constraint states within H steps (default: the whole episode, until termination)",
    )
    plan.add_argument(
        "--plot",
        default=None,
        metavar="FILE.png",
        help="also draw return against risk and the policies (.png, .pdf or .svg)",
    )


def files(args):
    """``(outputs, inputs)`` of the command (see :mod:`bicrl.cli.files`)."""
    from bicrl.io import NamedPath
    from bicrl.io.output_lock import lock_path

    out = Path(args.out)
    outputs = [NamedPath("--out", out), NamedPath("--out", lock_path(out), f"the lock file of {out}")]
    if args.plot is not None:
        outputs.append(NamedPath("--plot", Path(args.plot)))
    inputs = [NamedPath("--posterior", Path(args.posterior))]
    if args.env is not None:
        inputs += environment_inputs(args.env)
    return outputs, inputs


def _environment(args, tree):
    """The environment to plan in and its action names (or None): from ``--env``, else from the posterior."""
    from bicrl.cli.report import check_environment_matches
    from bicrl.io import environment_of_posterior, read_environment
    from bicrl.model.gridworld import ACTION_NAMES

    if args.env is None:
        environment = environment_of_posterior(tree, args.posterior)
        # A gridworld's 4 actions have names; a point mass (its states' x and y stored) or tabular MDP's do not.
        point_mass = "x" in tree["constant_data"].data_vars
    else:
        environment = read_environment(args.env)
        check_environment_matches(environment, tree, args.env, args.posterior)
        point_mass = hasattr(environment, "positions")
    gridworld = environment.grid_shape is not None and not point_mass and environment.mdp.n_actions == len(ACTION_NAMES)
    return environment, ACTION_NAMES if gridworld else None


def run(args) -> int:
    """Run ``bicrl plan``; return the exit status."""
    import sys

    out = check_output_file(Path(args.out), "--out")
    plot = None if args.plot is None else check_output_file(Path(args.plot), "--plot")
    if plot is not None and plot.suffix.lower() not in PLOT_SUFFIXES:
        raise UsageError(f"--plot: {plot} must end in {', '.join(PLOT_SUFFIXES)} (the figure's format)")

    from bicrl.analysis.planning import comparison_table, plan_policies
    from bicrl.analysis.posterior_draws import constraint_probabilities, posterior_draws
    from bicrl.analysis.summary import map_constraints
    from bicrl.io import atomic_write_all, policy_document, policy_text, read_posterior, text_writer
    from bicrl.io.atomic_writes import remove_stale_temporaries
    from bicrl.io.output_lock import output_lock

    tree = read_posterior(args.posterior)
    refuse_non_state_posterior(tree, args.posterior, "plan")
    environment, action_names = _environment(args, tree)
    draws = posterior_draws(tree, args.draws)
    horizon = "the whole episode" if args.horizon is None else f"{args.horizon} steps"
    print(
        f"Planning from {args.posterior}: {draws.penalty.size} draws ({draws.n_chains} chain(s), evenly thinned), "
        f"{environment.mdp.n_states} states, {len(environment.start_states)} start state(s), violations over {horizon}"
    )
    policies = plan_policies(environment, draws, map_constraints(tree), risk=args.risk, horizon=args.horizon)
    chosen = policies["chance_constrained" if args.risk is not None else "bayes_optimal"]
    print()
    print(comparison_table(policies))
    if environment.true_constraints is None:
        print("(no true constraints known: no metrics under the truth)")
    if chosen.feasible is False:
        print(
            f"bicrl: warning: --risk {args.risk:g}: no policy found keeps P(violation | D) <= {args.risk:g} from every "
            f"start; {out} holds the least risky one found "
            f"(P = {float(chosen.metrics.violation_probability.max()):.3g})",
            file=sys.stderr,
        )
    document = policy_document(
        chosen,
        policies,
        posterior=args.posterior,
        draws=draws,
        environment=environment,
        horizon=args.horizon,
        action_names=action_names,
    )
    writes = [(out, text_writer(policy_text(document)))]
    if plot is not None:
        from bicrl.analysis.planning_plots import planning_figure

        figure = planning_figure(environment, policies, constraint_probabilities(draws))
        writes.append((plot, lambda temporary: figure.savefig(temporary, dpi=120)))
    # One writer per POLICY.json; what a killed run (kill -9) left goes (none is a live writer's: we hold the lock).
    with output_lock(out):
        for path, _ in writes:
            remove_stale_temporaries(path)
        atomic_write_all(writes)
    multiplier = "" if chosen.lagrange_multiplier is None else f", lambda {chosen.lagrange_multiplier:.4g}"
    print()
    print(f"Wrote {out} ({chosen.method}{multiplier})" + ("" if plot is None else f" and {plot}"))
    return 0
