"""Unit properties of the informed (locally balanced) kernel.

Deterministic checks of the proposal and of the Metropolis-Hastings correction against
hand computations on a 3-state MDP whose log joints are enumerated, detailed balance of
the flip move, NaN handling, and the cache invariants (the state's neighbour
log-likelihoods equal fresh evaluations). Against exact posteriors: test_kernels_exact.py.
"""

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
import pytest
from jax.scipy.special import logsumexp
from numpyro.infer.util import log_density

from bicrl.model import bicrl_model, make_demonstrations, mdp_from_dense
from bicrl.model.bicrl_model import constraint_log_likelihood
from bicrl.samplers import GridWalk
from bicrl.samplers.density import split_log_density
from bicrl.samplers.informed import InformedFlip, informed_log_acceptance, informed_log_weights
from bicrl.samplers.multiflip import InformedMultiFlip, product_log_proposal

# Every case compiles an informed kernel of its own: in the slow run, which CI runs too (benchmarks/README.md,
# "Wall time of the test suite").
pytestmark = pytest.mark.slow

PENALTY = -3.0
PRIOR = dist.Bernoulli(0.3)


@pytest.fixture
def three_states(float64):
    """A 3-state, 2-action MDP (state 2 terminal) and a few disjoint pairs."""
    transitions = np.array(
        [
            [[0.1, 0.8, 0.1], [0.6, 0.1, 0.3]],
            [[0.2, 0.1, 0.7], [0.5, 0.4, 0.1]],
            [[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]],
        ]
    )
    mdp = mdp_from_dense(transitions, np.array([-1.0, -1.0, 2.0]), [2], 0.9)
    demonstrations = make_demonstrations([0, 1, 0, 1, 0], [0, 0, 1, 0, 0], None, n_states=3, n_actions=2)
    kwargs = {"beta": 1.0, "penalty_prior": dist.Uniform(-10.0, 0.0), "constraint_prior": PRIOR}
    return mdp, demonstrations, kwargs


def _log_joints(mdp, demonstrations, kwargs, penalty=PENALTY):
    """Log joint of every configuration (row i = binary expansion of i, state 0 first)."""
    configurations = (np.arange(8)[:, None] >> np.arange(3)[None, :]) & 1
    log_joints = [
        float(log_density(bicrl_model, (mdp, demonstrations), kwargs, {"constraints": c, "penalty": penalty})[0])
        for c in jnp.asarray(configurations, jnp.int32)
    ]
    return configurations, np.array(log_joints)


def _index(bits):
    return int(np.sum(np.asarray(bits) << np.arange(len(bits))))


def _neighbour_log_ratios(configurations, log_joints, x):
    """log pi(flip_k x) - log pi(x) for k = 0, 1, 2."""
    neighbours = [_index(np.where(np.arange(3) == k, 1 - configurations[x], configurations[x])) for k in range(3)]
    return jnp.asarray(log_joints[neighbours] - log_joints[x])


def _hand_proposal(configurations, log_joints, x):
    """sqrt(pi(y)/pi(x)) / Z(x) over the one-bit neighbours of configuration x, and log Z(x)."""
    neighbours = [_index(np.where(np.arange(3) == k, 1 - configurations[x], configurations[x])) for k in range(3)]
    weights = np.exp(0.5 * (log_joints[neighbours] - log_joints[x]))
    return neighbours, weights / weights.sum(), np.log(weights.sum())


def test_proposal_probabilities_sum_to_one_and_follow_the_square_root_rule():
    log_prior_change = jnp.array([0.3, -0.2, 0.0, 1.1])
    neighbour_log_likelihood = jnp.array([-5.0, -7.5, -4.0, -12.0])
    log_weights = informed_log_weights(log_prior_change, neighbour_log_likelihood, -6.0)
    probabilities = np.asarray(jax.nn.softmax(log_weights))
    ratio = np.exp(np.asarray(log_prior_change) + np.asarray(neighbour_log_likelihood) + 6.0)
    np.testing.assert_allclose(probabilities.sum(), 1.0, rtol=1e-6)
    np.testing.assert_allclose(probabilities, np.sqrt(ratio) / np.sqrt(ratio).sum(), rtol=1e-5)


def test_nan_neighbours_get_zero_weight_and_an_undefined_ratio_rejects():
    log_weights = informed_log_weights(jnp.zeros(3), jnp.array([-1.0, jnp.nan, -2.0]), -1.5)
    assert np.isneginf(float(log_weights[1]))
    probabilities = np.asarray(jax.nn.softmax(log_weights))
    assert probabilities[1] == 0.0 and np.isclose(probabilities.sum(), 1.0)
    assert np.isneginf(float(informed_log_acceptance(jnp.full(3, -jnp.inf), jnp.full(3, -jnp.inf))))
    # A NaN in the current neighbourhood never becomes a proposal.
    keys = jax.random.split(jax.random.key(0), 2000)
    draws = jax.vmap(lambda key: jax.random.categorical(key, log_weights))(keys)
    assert not np.any(np.asarray(draws) == 1)


def test_flip_move_proposal_and_acceptance_match_a_hand_computation(three_states):
    mdp, demonstrations, kwargs = three_states
    configurations, log_joints = _log_joints(mdp, demonstrations, kwargs)
    start = {"constraints": jnp.array([1, 0, 0], jnp.int32), "penalty": jnp.asarray(PENALTY)}
    # A huge flip ratio makes every move a flip (a penalty move has probability 1e-12).
    kernel = InformedFlip(flip_ratio=1e12)
    args = (mdp, demonstrations)
    initial = kernel.init(jax.random.key(0), 0, start, args, kwargs)
    step = jax.jit(lambda state: kernel.sample(state, args, kwargs))

    @jax.jit
    def proposal(state):
        # The step splits off a key for the (here absent) Gibbs step, then draws its move.
        _, key_step = jax.random.split(state.rng_key)
        states = jax.tree.map(lambda leaf: leaf[None], state._replace(rng_key=key_step))
        return jax.vmap(kernel._propose)(states)

    x = _index(start["constraints"])
    neighbours, probabilities, log_z_current = _hand_proposal(configurations, log_joints, x)
    seen_sites = set()
    for seed in range(12):
        state = initial._replace(rng_key=jax.random.key(seed))
        plan = proposal(state)
        np.testing.assert_allclose(np.asarray(jax.nn.softmax(plan.flip.log_weights[0])), probabilities, rtol=1e-7)
        site = int(plan.flip.site[0])
        seen_sites.add(site)
        _, _, log_z_proposal = _hand_proposal(configurations, log_joints, neighbours[site])
        expected_accept = min(1.0, float(np.exp(log_z_current - log_z_proposal)))
        new_state = step(state)
        np.testing.assert_allclose(float(new_state.accept_prob), expected_accept, rtol=1e-7)
        assert int(new_state.stats.flip_proposals) == 1
    assert len(seen_sites) >= 2


def test_flip_kernel_satisfies_detailed_balance_on_the_enumerated_target(three_states):
    mdp, demonstrations, kwargs = three_states
    configurations, log_joints = _log_joints(mdp, demonstrations, kwargs)
    prior = PRIOR.probs
    log_likelihoods = log_joints - np.array(
        [np.sum(np.where(c == 1, np.log(prior), np.log1p(-prior))) for c in configurations]
    )
    transition = np.zeros((8, 8))
    for x in range(8):
        bits = jnp.asarray(configurations[x])
        bit_log_prior = jnp.log(jnp.array([[1 - prior] * 3, [prior] * 3]))
        change = jnp.where(bits == 1, bit_log_prior[0] - bit_log_prior[1], bit_log_prior[1] - bit_log_prior[0])
        neighbours = [_index(np.where(np.arange(3) == k, 1 - configurations[x], configurations[x])) for k in range(3)]
        weights = informed_log_weights(change, jnp.asarray(log_likelihoods[neighbours]), log_likelihoods[x])
        for k, y in enumerate(neighbours):
            y_bits = jnp.asarray(configurations[y])
            y_change = jnp.where(y_bits == 1, bit_log_prior[0] - bit_log_prior[1], bit_log_prior[1] - bit_log_prior[0])
            y_neighbours = [
                _index(np.where(np.arange(3) == j, 1 - configurations[y], configurations[y])) for j in range(3)
            ]
            y_weights = informed_log_weights(y_change, jnp.asarray(log_likelihoods[y_neighbours]), log_likelihoods[y])
            accept = np.exp(min(0.0, float(informed_log_acceptance(weights, y_weights))))
            transition[x, y] = float(jnp.exp(weights[k] - logsumexp(weights))) * accept
        transition[x, x] = 1.0 - transition[x].sum()
    target = np.exp(log_joints - logsumexp(log_joints))
    flow = target[:, None] * transition
    np.testing.assert_allclose(flow, flow.T, atol=1e-12)
    np.testing.assert_allclose(target @ transition, target, atol=1e-12)


@pytest.mark.parametrize(
    "constraint_prior",
    [dist.Bernoulli(0.4), pytest.param(dist.Beta(2.0, 3.0), marks=pytest.mark.slow)],
    ids=["bernoulli", "hierarchical"],
)
def test_cached_neighbourhood_equals_fresh_evaluations(three_states, constraint_prior):
    mdp, demonstrations, kwargs = three_states
    kwargs = {**kwargs, "constraint_prior": constraint_prior}
    args = (mdp, demonstrations)
    kernel = InformedFlip(flip_ratio=2.0, step_size=2.0, init="prior")
    state = kernel.init(jax.random.split(jax.random.key(3), 2), 0, None, args, kwargs)
    state = jax.jit(lambda s: jax.lax.fori_loop(0, 15, lambda i, s: kernel.sample(s, args, kwargs), s))(state)
    assert int(state.stats.flip_proposals.sum()) > 0 and int(state.stats.penalty_proposals.sum()) > 0
    for chain in range(2):
        z = jax.tree.map(lambda leaf, c=chain: leaf[c], state.z)
        log_joint = float(log_density(bicrl_model, args, kwargs, z)[0])
        np.testing.assert_allclose(float(state.potential_energy[chain]), -log_joint, rtol=1e-8)
        cold = jnp.zeros(3)
        fresh = split_log_density(bicrl_model, args, kwargs, z, cold)
        np.testing.assert_allclose(float(state.log_prior[chain]), float(fresh.log_prior), rtol=1e-10)
        for k in range(3):
            flipped = z["constraints"].at[k].set(1 - z["constraints"][k])
            expected = constraint_log_likelihood(mdp, demonstrations, flipped, z["penalty"], 1.0)[0]
            np.testing.assert_allclose(float(state.neighbour_log_likelihood[chain, k]), float(expected), rtol=1e-7)


def _poisoned_model(mdp, demonstrations, beta=1.0, penalty_prior=None, constraint_prior=None, warm_start=None):
    """The BICRL sites, with a NaN log-likelihood whenever bit 0 is on (a failed solve)."""
    with numpyro.plate("state", mdp.n_states):
        constraints = numpyro.sample("constraints", dist.Bernoulli(0.5))
    penalty = numpyro.sample("penalty", penalty_prior)
    log_likelihood, solution = constraint_log_likelihood(mdp, demonstrations, constraints, penalty, beta, warm_start)
    numpyro.factor("log_likelihood", jnp.where(constraints[0] == 1, jnp.nan, log_likelihood))
    if warm_start is not None:
        numpyro.deterministic("value_function", solution.values)


def test_a_state_with_a_nan_log_joint_is_never_proposed_or_entered(three_states):
    mdp, demonstrations, kwargs = three_states
    kwargs = {"beta": 1.0, "penalty_prior": kwargs["penalty_prior"]}
    args = (mdp, demonstrations)
    kernel = InformedFlip(_poisoned_model, flip_ratio=3.0, step_size=2.0)
    start = {"constraints": jnp.zeros((2, 3), jnp.int32), "penalty": jnp.full(2, PENALTY)}
    state = kernel.init(jax.random.split(jax.random.key(1), 2), 0, start, args, kwargs)
    assert np.all(np.isnan(np.asarray(state.neighbour_log_likelihood[:, 0])))

    def body(state, _):
        state = kernel.sample(state, args, kwargs)
        return state, state.z["constraints"][:, 0]

    state, bit_zero = jax.jit(lambda s: jax.lax.scan(body, s, None, length=200))(state)
    assert not np.any(np.asarray(bit_zero))
    assert int(state.stats.flip_accepts.sum()) > 0 and np.all(np.isfinite(np.asarray(state.potential_energy)))


@pytest.mark.slow
def test_vectorised_chains_equal_single_chains_and_start_like_grid_walk(three_states):
    mdp, demonstrations, kwargs = three_states
    args = (mdp, demonstrations)
    kernel = InformedFlip(flip_ratio=2.0, step_size=2.0, init="prior")
    keys = jax.random.split(jax.random.key(7), 2)
    batch = kernel.init(keys, 0, None, args, kwargs)
    grid_walk = GridWalk(init="prior").init(keys, 0, None, args, kwargs)
    for name in ("constraints", "penalty"):
        np.testing.assert_array_equal(np.asarray(batch.z[name]), np.asarray(grid_walk.z[name]))
    batch = jax.jit(lambda s: jax.lax.fori_loop(0, 10, lambda i, s: kernel.sample(s, args, kwargs), s))(batch)
    single_kernel = InformedFlip(flip_ratio=2.0, step_size=2.0, init="prior")
    for chain, key in enumerate(keys):
        state = single_kernel.init(key, 0, None, args, kwargs)
        state = jax.jit(lambda s: jax.lax.fori_loop(0, 10, lambda i, s: single_kernel.sample(s, args, kwargs), s))(
            state
        )
        np.testing.assert_array_equal(np.asarray(state.z["constraints"]), np.asarray(batch.z["constraints"][chain]))
        np.testing.assert_allclose(float(state.z["penalty"]), float(batch.z["penalty"][chain]), rtol=1e-12)


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"flip_ratio": 0.0}, "flip_ratio"),
        ({"flip_ratio": float("nan")}, "flip_ratio"),
        ({"step_size": -1.0}, "step_size"),
        ({"init": "random"}, "init"),
    ],
)
def test_bad_settings_are_refused(options, match):
    with pytest.raises(ValueError, match=match):
        InformedFlip(**options)


def test_a_start_outside_the_prior_support_is_refused(three_states):
    mdp, demonstrations, kwargs = three_states
    start = {"constraints": jnp.zeros(3, jnp.int32), "penalty": jnp.asarray(5.0)}
    with pytest.raises(ValueError, match="init_params"):
        InformedFlip().init(jax.random.key(0), 0, start, (mdp, demonstrations), kwargs)


def test_multi_flip_kernel_satisfies_detailed_balance_on_the_enumerated_target(three_states):
    mdp, demonstrations, kwargs = three_states
    configurations, log_joints = _log_joints(mdp, demonstrations, kwargs)
    scale = 0.7

    def log_ratios(x):
        return _neighbour_log_ratios(configurations, log_joints, x)

    transition = np.zeros((8, 8))
    for x in range(8):
        for y in range(8):
            flips = jnp.asarray(configurations[x] != configurations[y])
            if x == y:
                continue
            forward = float(product_log_proposal(log_ratios(x), flips, scale))
            backward = float(product_log_proposal(log_ratios(y), flips, scale))
            log_accept = min(0.0, log_joints[y] - log_joints[x] + backward - forward)
            transition[x, y] = np.exp(forward + log_accept)
        transition[x, x] = 1.0 - transition[x].sum()
    assert np.all(transition >= 0)
    target = np.exp(log_joints - logsumexp(log_joints))
    flow = target[:, None] * transition
    np.testing.assert_allclose(flow, flow.T, atol=1e-12)
    # Moves of two and three bits have positive probability.
    assert transition[0, 3] > 0 and transition[0, 7] > 0


def test_product_proposal_probabilities():
    log_ratios = jnp.array([0.0, 2.0, -3.0, jnp.nan])
    flips = jnp.array([True, False, True, False])
    scale = 0.5
    flip = scale / (1.0 + np.exp(-np.array([0.0, 2.0, -3.0])))
    expected = np.log(flip[0]) + np.log1p(-flip[1]) + np.log(flip[2]) + 0.0  # NaN: never flips
    np.testing.assert_allclose(float(product_log_proposal(log_ratios, flips, scale)), expected, rtol=1e-6)
    # A NaN bit cannot be flipped; with scale 1 a bit whose flip is certain to help flips with sigmoid(ratio).
    assert np.isneginf(float(product_log_proposal(log_ratios, jnp.array([False, False, False, True]), scale)))
    np.testing.assert_allclose(
        float(product_log_proposal(jnp.array([30.0]), jnp.array([False]), 1.0)), -30.0, rtol=1e-6
    )


def test_multi_flip_move_acceptance_matches_a_hand_computation(three_states):
    mdp, demonstrations, kwargs = three_states
    configurations, log_joints = _log_joints(mdp, demonstrations, kwargs)
    start = {"constraints": jnp.array([1, 0, 1], jnp.int32), "penalty": jnp.asarray(PENALTY)}
    kernel = InformedMultiFlip(flip_ratio=1e12, flip_scale=0.9)
    args = (mdp, demonstrations)
    initial = kernel.init(jax.random.key(0), 0, start, args, kwargs)
    step = jax.jit(lambda state: kernel.sample(state, args, kwargs))
    x = _index(start["constraints"])
    sizes = set()
    for seed in range(10):
        state = initial._replace(rng_key=jax.random.key(seed))
        new_state = step(state)
        # Recover the proposal from the step's own key split (Gibbs key, then the move's keys).
        _, key_step = jax.random.split(state.rng_key)
        _, key_flips, *_ = jax.random.split(key_step, 5)
        ratios_x = _neighbour_log_ratios(configurations, log_joints, x)
        flips = np.asarray(jax.random.uniform(key_flips, (3,)) < 0.9 * jax.nn.sigmoid(ratios_x))
        y = _index(np.where(flips, 1 - configurations[x], configurations[x]))
        ratios_y = _neighbour_log_ratios(configurations, log_joints, y)
        log_ratio = (
            log_joints[y]
            - log_joints[x]
            + float(product_log_proposal(ratios_y, jnp.asarray(flips), 0.9))
            - float(product_log_proposal(ratios_x, jnp.asarray(flips), 0.9))
        )
        np.testing.assert_allclose(float(new_state.accept_prob), min(1.0, np.exp(log_ratio)), rtol=1e-6)
        sizes.add(int(flips.sum()))
    assert max(sizes) >= 2
