"""``bicrl simulate``: Boltzmann demonstrations of an environment's true constraints, as DEMOS.csv."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bicrl.cli.files import check_memory, check_output_file, environment_inputs
from bicrl.cli.options import HelpFormatter, UsageError, finite_float, integer_at_least, seed

__all__ = ["add_parser", "files", "run"]


def add_parser(commands) -> None:
    """Add ``simulate`` to the sub-parsers ``commands``."""
    simulate = commands.add_parser(
        "simulate", help="simulate Boltzmann demonstrations of the true constraints", formatter_class=HelpFormatter
    )
    simulate.add_argument("--env", required=True, metavar="ENV.json", help="needs true_constraints and true_penalty")
    simulate.add_argument("--trajectories", type=integer_at_least(1), required=True, metavar="N", help="how many")
    simulate.add_argument(
        "--beta", type=finite_float(positive=False), required=True, metavar="B", help="rationality of the expert"
    )
    simulate.add_argument("--seed", type=seed, required=True, metavar="S", help="seed of jax.random.key")
    simulate.add_argument("--out", required=True, metavar="DEMOS.csv", help="output file")
    simulate.add_argument(
        "--max-length", type=integer_at_least(1), default=None, metavar="L", help="cut trajectories (default 10 S)"
    )


def files(args):
    """``(outputs, inputs)`` of the command (see :mod:`bicrl.cli.files`)."""
    from bicrl.io import NamedPath

    return [NamedPath("--out", Path(args.out))], environment_inputs(args.env)


def run(args) -> int:
    """Run ``bicrl simulate``; return the exit status."""
    from bicrl.io import read_environment, write_demonstrations

    out = check_output_file(Path(args.out), "--out")
    environment = read_environment(args.env)
    # With constraint_on state_action the expert's truth is its constrained (state, action) pairs.
    truth = environment.true_state_actions if environment.constrains_state_actions else environment.true_constraints
    if truth is None or environment.true_penalty is None:
        missing = "true_constraints" if truth is None else "true_penalty"
        raise UsageError(f"{args.env}: {missing}: needed to simulate an expert (add it to the environment file)")
    starts = np.asarray(environment.start_states)
    if np.all(np.asarray(environment.mdp.terminal)[starts]):
        raise UsageError(f"{args.env}: start: every start state is terminal, so trajectories would be empty")
    # Rollouts hold (trajectories, max length) states, actions, flags and two uniforms, and copies of them.
    max_length = args.max_length if args.max_length is not None else 10 * environment.mdp.n_states
    check_memory(
        "--trajectories",
        f"{args.trajectories} trajectories of up to {max_length} steps",
        2 * 17 * args.trajectories * max_length,
    )

    import jax

    from bicrl.model.demonstrations import simulate_boltzmann_demonstrations

    demonstrations = simulate_boltzmann_demonstrations(
        jax.random.key(args.seed),
        environment.mdp,
        truth.astype(int),
        environment.true_penalty,
        args.beta,
        args.trajectories,
        environment.start_states,
        max_length=args.max_length,
    )
    write_demonstrations(out, demonstrations, environment)
    print(f"Wrote {out}: {args.trajectories} trajectories, {demonstrations.n_pairs} state-action pairs")
    return 0
