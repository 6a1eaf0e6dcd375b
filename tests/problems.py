"""Small problems shared by tests: Boltzmann demonstrations of an environment's own truth."""

import jax
import numpy as np

from bicrl.model import simulate_boltzmann_demonstrations


def demonstrations_of_the_truth(environment, n_trajectories: int, seed: int = 1, beta: float = 1.0):
    """``n_trajectories`` Boltzmann trajectories (rationality ``beta``) under the environment's true constraints."""
    return simulate_boltzmann_demonstrations(
        jax.random.key(seed),
        environment.mdp,
        environment.true_constraints.astype(np.int32),
        environment.true_penalty,
        beta,
        n_trajectories,
        environment.start_states,
    )
