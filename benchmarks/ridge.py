"""Does the ridge carry posterior mass? The penalty's marginal posterior by exact enumeration.

The ridge: penalties near the living reward (-1), where a constraint bit barely changes
the likelihood, so that under independent ``Bernoulli(0.5)`` bits every configuration
there weighs about the same. Whether it holds real posterior mass, or only traps
samplers, is a question about the marginal ``p(r | D) ∝ p(r) sum_C p(C) L(C, r)``, computed
here exactly on a 3 x 4 gridworld (12 states, every configuration enumerated by
:func:`bicrl.analysis.exact.exact_posteriors`, the penalty by quadrature) for several numbers
of demonstrations and three constraint priors.

Printed per case: ``P(r > -3 | D)`` (the ridge's mass), ``E[r | D]`` and the expected number
of bits on. Results and what they do and do not settle are in benchmarks/README.md.

    .venv/bin/python benchmarks/ridge.py [--seed 0]
"""

from __future__ import annotations

import argparse

import jax
import numpy as np
import numpyro  # noqa: F401  # before arviz
import numpyro.distributions as dist

from bicrl.analysis.exact import exact_posteriors
from bicrl.model.demonstrations import simulate_boltzmann_demonstrations
from bicrl.model.gridworld import gridworld

RIDGE_THRESHOLD = -3.0
PRIORS = {
    "Bernoulli(0.5)": dist.Bernoulli(probs=0.5),
    "Beta(1, 1)": dist.Beta(1.0, 1.0),
    "Beta(1, 9)": dist.Beta(1.0, 9.0),
}


def parse_arguments(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="seed of the demonstrations")
    return parser.parse_args(argv)


def small_problem(n_trajectories: int, seed: int):
    environment = gridworld(
        3, 4, goal=[(0, 0)], start=[(2, 3)], slip=0.1, gamma=0.95, true_constraints=[(1, 1), (1, 2)], true_penalty=-10.0
    )
    truth = np.asarray(environment.true_constraints, np.int32)
    demonstrations = simulate_boltzmann_demonstrations(
        jax.random.key(seed), environment.mdp, truth, -10.0, 1.0, n_trajectories, environment.start_states
    )
    return environment, demonstrations


def exact_section(seed: int):
    print("## 3 x 4 gridworld, exact enumeration (2 true constraints, penalty -10, beta 1)\n")
    print("| demos | prior | P(r > -3) | E[r] | E[bits on] |")
    print("|---|---|---|---|---|")
    for n_trajectories in (5, 20, 80):
        environment, demonstrations = small_problem(n_trajectories, seed)
        posteriors = exact_posteriors(environment.mdp, demonstrations, constraint_priors=list(PRIORS.values()))
        for name, exact in zip(PRIORS, posteriors, strict=True):
            grid = exact.penalty_grid
            ridge_mass = float(np.sum((exact.penalty_density * exact.penalty_weights)[grid >= RIDGE_THRESHOLD]))
            bits = float(exact.constraint_marginals.sum())
            print(f"| {n_trajectories} | {name} | {ridge_mass:.3f} | {exact.penalty_mean:.2f} | {bits:.2f} |")
    print()


def main(argv=None):
    options = parse_arguments(argv)
    exact_section(options.seed)


if __name__ == "__main__":
    main()
