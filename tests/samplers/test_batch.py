"""Grid Walk on a batch of problems: the same draws as separate runs, exact padding.

The batch is run as the library runs it (active learning, the paper's figures): a sampler
built once by :func:`grid_walk_batch_sampler`, called on one typed key per problem.
"""

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from numpyro.infer.util import log_density

from bicrl.model import (
    bellman_q_values,
    bicrl_model,
    gridworld,
    make_problem,
    mdp_from_dense,
    simulate_boltzmann_demonstrations,
)
from bicrl.model.demonstrations import make_demonstrations
from bicrl.model.priors import paper_constraint_prior
from bicrl.samplers.batch import grid_walk_batch_sampler, keys_from_seeds, pad_demonstrations, padding_log_likelihood
from bicrl.samplers.run import run_grid_walk
from bicrl.samplers.run_settings import make_run_settings
from tests.conftest import true_constraint_vector

# Every case compiles a batch sampler of its own: in the slow run, which CI runs too (benchmarks/README.md,
# "Wall time of the test suite").
pytestmark = pytest.mark.slow

STEPS = 300
SEEDS = (11, 12, 13)


def _environment():
    return gridworld(
        3, 3, goal=[(0, 0)], start=[(2, 2)], slip=0.1, gamma=0.9, true_constraints=[(1, 1)], true_penalty=-8.0
    )


def _problems(environment, trajectories=(3, 5, 2)):
    """Demonstrations of different lengths (so that two of the three are padded)."""
    return [
        simulate_boltzmann_demonstrations(
            jax.random.key(seed),
            environment.mdp,
            true_constraint_vector(environment),
            environment.true_penalty,
            1.0,
            n,
            environment.start_states,
        )
        for seed, n in enumerate(trajectories)
    ]


# Independent bits (the paper's prior): the starting points below give no shared probability.
PAPER_PRIOR = {"constraint_prior": paper_constraint_prior()}


def _run_batch(mdp, problems, seeds, *, rewards=None, init_params=None, **settings):
    """One Grid-Walk chain per problem, problem ``b`` keyed by ``jax.random.key(seeds[b])``."""
    sample = grid_walk_batch_sampler(mdp, **PAPER_PRIOR, **settings)
    return sample(keys_from_seeds(seeds), problems, rewards=rewards, init_params=init_params)


def _assert_same_chain(batch, index, mcmc):
    samples = mcmc.get_samples()
    for name in ("constraints", "penalty"):
        np.testing.assert_array_equal(np.asarray(batch.samples[name][index]), np.asarray(samples[name]))
    log_joint = -np.asarray(mcmc.get_extra_fields()["potential_energy"])
    np.testing.assert_allclose(np.asarray(batch.log_joint[index]), log_joint, rtol=1e-5)
    np.testing.assert_array_equal(np.asarray(batch.accept_prob[index] > 0), mcmc.get_extra_fields()["accept_prob"] > 0)
    map_state = mcmc.last_state.map_estimate.z
    for name in ("constraints", "penalty"):
        np.testing.assert_array_equal(np.asarray(batch.map_estimate[name][index]), np.asarray(map_state[name]))


@pytest.fixture(scope="module")
def separate_runs():
    """Three problems of different lengths and their separate ``run_grid_walk`` chains."""
    environment = _environment()
    problems = _problems(environment)
    runs = [
        run_grid_walk(
            make_problem(environment.mdp, problem, **PAPER_PRIOR), make_run_settings(num_samples=STEPS, seed=seed)
        )
        for problem, seed in zip(problems, SEEDS, strict=True)
    ]
    return environment, problems, runs


@pytest.fixture(scope="module")
def mapped_batch(separate_runs):
    environment, problems, _ = separate_runs
    return _run_batch(environment.mdp, problems, SEEDS, num_samples=STEPS)


@pytest.mark.parametrize("method", ["map", "vmap"])
def test_batch_gives_the_draws_of_separate_runs(separate_runs, mapped_batch, method):
    environment, problems, runs = separate_runs
    assert len({problem.n_pairs for problem in problems}) == 3
    if method == "map":
        batch = mapped_batch
    else:
        batch = _run_batch(environment.mdp, problems, SEEDS, num_samples=STEPS, method=method)
    assert batch.samples["constraints"].shape == (3, STEPS, 9)
    np.testing.assert_array_equal(batch.n_pairs, [problem.n_pairs for problem in problems])
    assert batch.n_padding.min() == 0 and batch.n_padding.max() > 0
    for index, mcmc in enumerate(runs):
        _assert_same_chain(batch, index, mcmc)


def test_reported_log_joint_is_that_of_the_unpadded_problem(separate_runs, mapped_batch):
    environment, problems, _ = separate_runs
    batch = mapped_batch
    density = jax.jit(lambda problem, z: log_density(bicrl_model, (environment.mdp, problem), PAPER_PRIOR, z)[0])
    for index, problem in enumerate(problems):
        assert batch.n_padding[index] == 0 or abs(padding_log_likelihood(environment.mdp, batch.n_padding[index])) > 1
        for draw in (0, STEPS // 2, STEPS - 1):
            z = {name: value[index, draw] for name, value in batch.samples.items()}
            assert float(batch.log_joint[index, draw]) == pytest.approx(float(density(problem, z)), rel=1e-5)
        map_z = {name: value[index] for name, value in batch.map_estimate.items()}
        assert float(batch.map_log_joint[index]) == pytest.approx(float(density(problem, map_z)), rel=1e-5)
        assert float(batch.map_log_joint[index]) >= float(np.max(batch.log_joint[index])) - 1e-3


def test_batch_with_starting_points_and_rewards_matches_a_separate_run():
    environment = _environment()
    problems = _problems(environment, (4, 2))
    init_params = {"constraints": np.array([[0, 0, 0, 0, 1, 0, 0, 0, 0], [1] * 9]), "penalty": np.array([-3.0, -12.0])}
    rewards = np.stack([np.asarray(environment.mdp.rewards), np.asarray(environment.mdp.rewards) - 0.5])
    batch = _run_batch(environment.mdp, problems, (5, 6), num_samples=STEPS, init_params=init_params, rewards=rewards)
    # The second problem is padded, starts with every bit on and has its own rewards.
    mdp = environment.mdp._replace(rewards=jnp.asarray(rewards[1], environment.mdp.rewards.dtype))
    start = {name: jnp.asarray(value[1]) for name, value in init_params.items()}
    separate = run_grid_walk(
        make_problem(mdp, problems[1], **PAPER_PRIOR), make_run_settings(num_samples=STEPS, seed=6), init_params=start
    )
    _assert_same_chain(batch, 1, separate)
    assert batch.n_padding[1] > 0


def test_a_padding_pair_adds_exactly_minus_log_a(float64):
    # A terminal state has no future: its Q is the same for every action, whatever (C, r_p).
    environment = gridworld(2, 3, goal=[(0, 0)], start=[(1, 2)], slip=0.2, gamma=0.9)
    mdp = environment.mdp
    demonstrations = make_demonstrations([5, 4, 1, 2, 5], [2, 0, 2, 2, 0], n_states=6, n_actions=4)
    padded = pad_demonstrations([demonstrations], mdp, length=12)
    assert padded.n_padding.tolist() == [7]
    # The first data set's leaves (the fields left None, demonstrators here, are no leaves).
    padded_problem = jax.tree.map(lambda field: field[0], padded.demonstrations)
    assert np.all(np.asarray(padded_problem.state[5:]) == 0)  # the goal
    constant = padding_log_likelihood(mdp, 7)
    assert constant == pytest.approx(-7 * np.log(4))
    density = jax.jit(
        lambda problem, z, beta: log_density(bicrl_model, (mdp, problem), {"beta": beta, **PAPER_PRIOR}, z)[0]
    )
    terminal_q = jax.jit(
        lambda z: bellman_q_values(mdp, jnp.where(z["constraints"] == 1, z["penalty"], mdp.rewards), mdp.rewards)[0]
    )
    for beta in (0.0, 1.0, 3.0):
        for key in jax.random.split(jax.random.key(0), 10):
            key_bits, key_penalty = jax.random.split(key)
            z = {
                "constraints": jax.random.bernoulli(key_bits, 0.5, (6,)).astype(jnp.int32),
                "penalty": jax.random.uniform(key_penalty, (), minval=-30.0, maxval=0.0),
            }
            assert np.ptp(np.asarray(terminal_q(z))) == 0.0
            difference = float(density(padded_problem, z, beta)) - float(density(demonstrations, z, beta))
            assert difference == pytest.approx(constant, abs=1e-10)


def test_map_trace_is_the_running_best_state(float64):
    environment = _environment()
    problems = _problems(environment, (3, 1))
    start = {"constraints": np.zeros((2, 9), np.int32), "penalty": np.array([-5.0, -20.0])}
    batch = _run_batch(environment.mdp, problems, (1, 2), num_samples=200, init_params=start, track_map=True)
    density = jax.jit(lambda problem, z: log_density(bicrl_model, (environment.mdp, problem), PAPER_PRIOR, z)[0])
    for index, problem in enumerate(problems):
        start_log_joint = float(density(problem, {name: value[index] for name, value in start.items()}))
        log_joint = np.asarray(batch.log_joint[index])
        trace = {name: np.asarray(value[index]) for name, value in batch.map_trace.items()}
        draws = {name: np.asarray(value[index]) for name, value in batch.samples.items()}
        improved = 0
        for t in range(200):
            best = int(np.argmax(log_joint[: t + 1]))
            expected = draws if log_joint[best] > start_log_joint else None
            for name in ("constraints", "penalty"):
                wanted = start[name][index] if expected is None else expected[name][best]
                np.testing.assert_array_equal(trace[name][t], wanted)
            improved += expected is not None
        assert improved > 0
        for name in ("constraints", "penalty"):
            np.testing.assert_array_equal(trace[name][-1], np.asarray(batch.map_estimate[name][index]))


def test_padding_needs_a_terminal_state():
    dense = np.full((2, 2, 2), 0.5)
    mdp = mdp_from_dense(dense, [0.0, -1.0], terminal=[], gamma=0.9)
    short = make_demonstrations([0], [1], n_states=2, n_actions=2)
    longer = make_demonstrations([0, 1], [1, 0], n_states=2, n_actions=2)
    with pytest.raises(ValueError, match="terminal state"):
        pad_demonstrations([short, longer], mdp)
    padded = pad_demonstrations([longer, longer], mdp)  # equal lengths need no padding
    assert padded.n_padding.tolist() == [0, 0]


BAD_CALLS = [
    ({"seeds": (1,)}, r"rng_keys must be a batch of 2 typed jax.random keys \(shape \(2,\)\), got .* shape \(1,\)"),
    ({"seeds": (1, -2)}, r"seeds\[1\] must be an integer >= 0, got -2"),
    ({"num_samples": 0}, "num_samples"),
    ({"method": "pmap"}, "method"),
    ({"init_params": {"constraints": np.zeros((2, 8)), "penalty": np.zeros(2)}}, "init_params\\['constraints'\\]"),
    ({"init_params": {"constraints": np.zeros((2, 9))}}, "init_params must be a dict"),
    ({"init_params": {"constraints": np.zeros((2, 9)), "penalty": np.array([-1.0, 5.0])}}, "zero posterior density"),
    ({"rewards": np.zeros((3, 9))}, "rewards must have shape"),
    ({"penalty_prior": dist.Normal(0.0, 1.0)}, "penalty"),
    ({"beta": -1.0}, "beta"),
    ({"flip_ratio": 0.0}, "flip_ratio"),
]


@pytest.mark.parametrize(("change", "message"), BAD_CALLS)
def test_bad_arguments_are_value_errors(change, message):
    environment = _environment()
    arguments = {"seeds": (1, 2), "num_samples": 10, **change}
    with pytest.raises(ValueError, match=message):
        _run_batch(environment.mdp, _problems(environment, (1, 2)), **arguments)


def test_bad_demonstrations_and_keys_are_value_errors():
    environment = _environment()
    problems = _problems(environment, (1, 2))
    with pytest.raises(ValueError, match="non-empty sequence"):
        pad_demonstrations(problems[0], environment.mdp)
    with pytest.raises(ValueError, match="length must be"):
        pad_demonstrations(problems, environment.mdp, length=problems[1].n_pairs - 1)
    bad = problems[0]._replace(state=problems[0].state.at[0].set(99))
    with pytest.raises(ValueError, match=r"demonstrations\[1\]"):
        pad_demonstrations([problems[0], bad], environment.mdp)
    sample = grid_walk_batch_sampler(environment.mdp, num_samples=5)
    with pytest.raises(ValueError, match="rng_keys"):
        sample(jax.random.key(0), problems)
    keys = keys_from_seeds([3, 2**32 - 1])
    np.testing.assert_array_equal(jax.random.key_data(keys[0]), jax.random.key_data(jax.random.key(3)))
    for seeds, message in (
        ([], "seeds must be a non-empty sequence"),
        ([3, 2**32], r"seeds\[1\] must be an integer in \[0, 4294967295\], got 4294967296"),
        ([1.5], r"seeds\[0\] must be an integer >= 0, got 1.5"),
    ):
        with pytest.raises(ValueError, match=message):
            keys_from_seeds(seeds)
