"""Kernels and per-task penalties: gibbs's shared default unchanged, the other kernels refusing them.

gibbs against the exact posterior of per-task penalties: tests/samplers/test_task_penalties_exact.py (slow).
"""

import hashlib

import jax
import numpy as np
import pytest

from bicrl.samplers.registry import run_sampler
from bicrl.samplers.run_settings import make_run_settings
from tests.model.test_tasks import multitask_problem, two_goal_tasks


@pytest.fixture(scope="module")
def tasks():
    return two_goal_tasks(n_trajectories=1)


def test_kernels_without_per_task_penalties_refuse_them(tasks):
    problem, _ = multitask_problem(tasks, task_penalties="hierarchical")
    with pytest.raises(ValueError, match="per-task penalties .* need sampler gibbs, not gridwalk"):
        run_sampler("gridwalk", problem, make_run_settings(num_samples=2, num_chains=1))


# gibbs's draws on the shared-penalty tasks problem, recorded on the commit before per-task
# penalties existed (21f80d2): the option's default must leave them bit for bit as they were.
SHARED_DRAWS = {
    "constraint_probability": "14b975d180c73755e96276afbcc3a116b07e6b17515a5380a545a4fd67f4def5",
    "constraints": "db23cd718b5ca41514518fb2fc52400379bbfdc95f698935655b9a40ebd04d1d",
    "penalty": "b5191489f3e7b75619559727e6b48d61983fd8facbf287144a2c636e53aa9d61",
    "last_state": "35a3fed2af7159c02bb8bfe2fef5b082e1873546704f201dea5e5cdd39047971",
}


def _digest(leaf) -> str:
    leaf = np.asarray(jax.random.key_data(leaf) if jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key) else leaf)
    return hashlib.sha256(str(leaf.dtype).encode() + str(leaf.shape).encode() + leaf.tobytes()).hexdigest()


# Slow: compiling gibbs on the union takes about 20 s on 2 cores.
@pytest.mark.slow
def test_shared_penalty_draws_of_gibbs_are_unchanged(tasks):
    problem, _ = multitask_problem(tasks, task_penalties="shared")
    mcmc = run_sampler("gibbs", problem, make_run_settings(num_samples=20, num_warmup=10, num_chains=2, seed=5))
    hashes = {site: _digest(value) for site, value in mcmc.get_samples(group_by_chain=True).items()}
    state = hashlib.sha256()
    for leaf in jax.tree.leaves(mcmc.last_state):
        state.update(_digest(leaf).encode())
    hashes["last_state"] = state.hexdigest()
    assert hashes == SHARED_DRAWS
