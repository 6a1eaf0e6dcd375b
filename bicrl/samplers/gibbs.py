"""Metropolised Gibbs sweeps over the bits and a conditional (griddy) draw of the penalty.

One step of :class:`GibbsSweep` is a sweep:

0. With a latent rationality (a ``beta_prior``), :data:`~bicrl.samplers.rationality_moves.RATIONALITY_MOVES`
   random-walk Metropolis-Hastings moves on ``log(beta)`` (per demonstrator, one
   demonstrator's beta per move in turn, with one beta per demonstrator) come first
   (:mod:`~bicrl.samplers.rationality_moves`), before the penalty grid of step 4 is built
   (its log likelihoods depend on ``beta``). Restarts (item 6) are then off: their bound
   compares chains at one rationality. With a hierarchical rationality (a
   ``beta_scale_prior``) as many moves on ``log(beta_scale)`` follow the betas' (given them,
   the scale's conditional holds only priors).
1. With a hierarchical ``Beta(a, b)`` constraint prior, ``constraint_probability`` is
   redrawn from its conjugate conditional (as in Grid Walk).
2. **Bits.** Every bit is visited once, in a fresh random order, and offered its flip
   with the Metropolised Gibbs acceptance ``min(1, pi(flip_k x) / pi(x))`` (Liu 1996:
   for a binary site this dominates the plain Gibbs draw in Peskun's order, since a
   bit the data ignore flips with probability 1 instead of 1/2). Each visit is one
   warm-started solve. The exact conditional ``P(C_k = 1 | rest)`` comes with it and is
   recorded (``conditional_probability``): its mean over the draws is the
   Rao-Blackwellised estimate of the marginal, whose diagnostics are defined even for a
   bit the data pin to one value (such a bit never moves, but its conditional was
   evaluated at every draw of everything else).
3. **Pairs.** ``pair_moves`` visits (default one per bit, in a fresh random order) each
   offer to flip a bit together with a *sibling*: a state that shares a predecessor with
   it (both are successors of one state under some actions, :func:`sibling_states`),
   drawn uniformly from the bit's siblings. An answer at a state depends on the rewards
   of its successors, so siblings are what the data couple: when both successors of a
   start state are constrained, "both on" and "both off" explain its answers alike and
   "one on" does not, and single flips cannot cross between the two (measured: chains
   stuck for 800 sweeps in either). The proposal is symmetric (the visited bit's position
   in the scan does not depend on the state, and its partner is drawn from a fixed list),
   so the plain Metropolis ratio applies. With feature constraints (a model with
   ``features``: one bit per feature) a bit's partner is drawn uniformly from every other
   feature instead: siblings are states, which features the data couple depends on the
   layout, and with the few features a layout has (K - 1 partners) a uniform partner is cheap
   to find; the proposal stays symmetric. With state-action constraints
   (``constraint_on="state_action"``) a bit's partners are the other actions of its state
   (:func:`~bicrl.model.state_actions.same_state_partners`): the data at a state compare its
   actions, so "two of its actions constrained" and "neither" can explain an answer alike
   where one flip alone does not; the list is fixed, so the proposal stays symmetric.
4. **Penalty.** Given the bits, the penalty's conditional is one-dimensional. Its log
   likelihood ``l_j`` is evaluated at the midpoints (in prior quantile) of ``K`` cells of
   equal prior mass, one solve each, warm-started from the previous sweep's grid.
   The proposal density ``q(r) ∝ prior(r) exp(l_j(r))`` (``j(r)`` the cell of ``r``) is
   drawn exactly (a cell from ``softmax(l)``, then the prior truncated to it, by its
   inverse CDF) and corrected by the independence Metropolis-Hastings ratio, in which the
   prior cancels:

       log alpha = [l(r') - l_j(r')] - [l(r) - l_j(r)].

   It is near 1 wherever the likelihood is flat within a cell, and it crosses the whole
   support in one move, however far apart the conditional's modes are. The grid is fixed
   given the bits, so ``penalty_moves`` draws from it cost one solve each. With
   ``walk_moves`` (off by default) that many Gaussian random-walk moves of sd
   ``walk_step_size`` follow, symmetric Metropolis moves: a conditional with a spike
   narrower than a cell (a sharp likelihood, e.g. a high ``beta``) makes the independence
   draws refuse to leave it (``l(r) - l_j(r)`` large), where a local step still moves.
5. **Joint moves** (off by default). ``joint_moves`` times a bit ``k`` drawn uniformly is
   flipped *and* the penalty redrawn from the grid built at the flipped bits (``K`` more
   solves, warm-started from the current grid), in one Metropolis-Hastings move:

       log alpha = log prior(C') - log prior(C) + [l(C', r') - l'_j(r')] - [l(C, r) - l_j(r)]
                   + logsumexp(l') - logsumexp(l),

   ``l`` and ``l'`` the grids at ``C`` and ``C' = flip_k C``. Up to the error within a
   cell this is the ratio of the two bit vectors' likelihoods with the penalty integrated
   out: a bit whose flip only pays once the penalty moves too (a state the demonstrations
   cross, kept on by a mild penalty that it itself holds there) can flip.

6. **Restarts in warm-up.** Twice in the warm-up (when the annealing ends and halfway from
   there to the end of the warm-up) a chain whose region provably holds less than
   ``restart_mass`` of the posterior (:mod:`bicrl.samplers.restarts`: the largest
   likelihood in it against one chain's bits with the penalty integrated out) is restarted
   from the state of a chain drawn uniformly from those that stay; its own key goes on, so the
   copies part during the rest of the warm-up. This is what frees a chain trapped near
   penalty 0 with "bonus" bits on the demonstrations' path (benchmarks/README.md, "Warm-up
   restarts"). Only the warm-up changes; the kept draws are an exact
   Markov chain from wherever it ends. ``restarts`` counts them per chain and
   ``log_mass_bound`` keeps its smallest bound. The check looks across chains, so
   :class:`~bicrl.samplers.chunked.ChunkedMCMC` makes it between chunks
   (:meth:`GibbsSweep.chain_check_steps`, :meth:`GibbsSweep.check_chains`), whatever the
   chain method; ``numpyro.infer.MCMC`` runs the kernel without restarts. The bound holds
   for feature bits as it does for state bits (it uses only the bits' prior and the
   likelihood), so restarts stay on with feature constraints.

**Per-task penalties** (several tasks with ``task_penalties="hierarchical"``,
:mod:`~bicrl.samplers.task_penalty_moves`): the sweep opens with one re-evaluation of the
current point (the tasks' log likelihoods, which the state does not keep), and
:data:`~bicrl.samplers.task_penalty_moves.TASK_HYPER_MOVES` moves each of
``penalty_location`` and ``penalty_spread`` follow the rationality's. Step 4's grid sets
every task's penalty to a cell's midpoint (cells of the task prior at the chain's current
hyperparameters) and keeps each task's log likelihood; each penalty move then draws every
task's penalty from its own grid, in one solve, and accepts each task's draw by its own test.
Walk moves, joint moves and restarts are not implemented for them (refused, or off).

Penalty priors without ``cdf``/``icdf`` get Gaussian random-walk moves with prior jumps
instead (:func:`~bicrl.samplers.density.propose_penalty`, jump probability 0.5), no
joint moves and no restarts.

A NaN log joint (value iteration did not converge) is never accepted, and a NaN grid
entry gets zero proposal weight.

The module is longer than the house's 400 lines on purpose: a sweep is one ``lax.scan``
whose body makes every kind of move (:meth:`GibbsSweep._sample_chains`), so that the
compiled program holds one value-iteration loop instead of one per kind of move (each
costs seconds of compilation), and the moves share that body's carry. The pieces that
stand alone live in :mod:`~bicrl.samplers.penalty_grid` and :mod:`~bicrl.samplers.restarts`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bicrl.model.bicrl_model import (
    CONSTRAINT_PROBABILITY_SITE,
    CONSTRAINTS_SITE,
    PENALTY_LOCATION_SITE,
    PENALTY_SITE,
    PENALTY_SPREAD_SITE,
    RATIONALITY_SCALE_SITE,
    RATIONALITY_SITE,
    bicrl_model,
)
from bicrl.model.mdp import sibling_states
from bicrl.model.state_actions import same_state_partners
from bicrl.samplers import penalty_grid, restarts
from bicrl.samplers.chain_batched import ChainBatchedKernel
from bicrl.samplers.density import conjugate_probability, propose_penalty
from bicrl.samplers.metropolis import MapEstimate, metropolis_accept, running_mean, select, update_map
from bicrl.samplers.rationality_moves import (
    RATIONALITY_MOVES,
    propose_log_rationality,
    rationality_prior_of,
    rationality_scale_prior_of,
)
from bicrl.samplers.task_penalty_moves import (
    TASK_HYPER_MOVES,
    draw_task_penalties,
    n_tasks_of,
    propose_location,
    task_cells,
    task_log_ratios,
    task_prior_log_probs,
)

__all__ = ["GibbsSweep", "GibbsState"]


class GibbsState(NamedTuple):
    i: jnp.ndarray
    z: dict
    potential_energy: jnp.ndarray
    log_prior: jnp.ndarray
    log_likelihood: jnp.ndarray
    value_function: jnp.ndarray
    grid_values: jnp.ndarray
    conditional_probability: jnp.ndarray
    accept_prob: jnp.ndarray
    mean_accept_prob: jnp.ndarray
    flip_rate: jnp.ndarray
    pair_flip_rate: jnp.ndarray
    joint_flip_rate: jnp.ndarray
    penalty_accept_prob: jnp.ndarray
    grid_log_likelihood: jnp.ndarray
    restarts: jnp.ndarray
    log_mass_bound: jnp.ndarray
    map_estimate: MapEstimate
    rng_key: jnp.ndarray


GibbsState.__doc__ = """State of :class:`GibbsSweep`.

 - **i** - sweeps done (0 at the start).
 - **z** - current latent values: ``constraints`` int32 (S,), ``penalty`` (), and
   ``constraint_probability`` () with a Beta prior, ``beta`` () or (D,) with a beta prior,
   ``beta_scale`` () with a hierarchical one; with per-task penalties ``penalty`` (T,),
   ``penalty_location`` () and ``penalty_spread`` ().
 - **potential_energy** - minus the model's log joint at ``z``.
 - **log_prior**, **log_likelihood** - its two parts.
 - **value_function** - (S,) value function of ``z`` (the warm start).
 - **grid_values** - (K, S) value functions at the penalty grid of the last sweep (its
   warm starts; zero-size without a grid).
 - **conditional_probability** - (S,) ``P(C_k = 1 | rest)`` at each bit's visit in the
   last sweep (the Rao-Blackwellised marginal is its mean over draws).
 - **accept_prob** - mean acceptance probability of the last sweep's moves (bits and penalty).
 - **mean_accept_prob** - running mean of ``accept_prob``.
 - **flip_rate** - fraction of single-bit visits of the last sweep that flipped their bit.
 - **pair_flip_rate** - fraction of pair visits of the last sweep that flipped their pair.
 - **joint_flip_rate** - fraction of joint moves of the last sweep that were taken.
 - **penalty_accept_prob** - mean acceptance probability of the last sweep's penalty moves.
 - **grid_log_likelihood** - (K,) log likelihood at the penalty grid of the current bits
   (from the last sweep; -inf before the first); with per-task penalties the union's, every
   task's penalty at the cell (the sweep keeps each task's apart, (K, T), and discards them).
 - **restarts** - int32, times the chain was restarted from another chain in the warm-up.
 - **log_mass_bound** - the smallest, over the warm-up checks so far, log of the bound on the
   share of the posterior mass in the chain's region (nan before the first check).
 - **map_estimate** - the highest log-joint state seen at the end of a sweep.
 - **rng_key** - the key of the next sweep.
"""


class _SweepCounts(NamedTuple):
    """What a sweep tallies as it goes, per chain: the bits' conditionals and the moves taken."""

    conditional: jnp.ndarray
    flips: jnp.ndarray
    pair_flips: jnp.ndarray
    joint_flips: jnp.ndarray
    bit_accept: jnp.ndarray
    penalty_accept: jnp.ndarray


def _count(value, name: str, minimum: int, allow_none: bool = False) -> int | None:
    """``value`` as an int if an integer >= ``minimum`` (or None if allowed), else a ValueError naming ``name``."""
    if allow_none and value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        either = "None or " if allow_none else ""
        raise ValueError(f"{name} must be {either}an integer >= {minimum}, got {value!r}")
    return int(value)


class GibbsSweep(ChainBatchedKernel):
    """Sweeps of Metropolised Gibbs bit updates and conditional penalty draws (see the module docstring).

    Parameters
    ----------
    model : callable
        The BICRL model (default :func:`bicrl.model.bicrl_model`), or one with the same
        sites and a ``warm_start`` keyword.
    grid_size : int
        Cells of the penalty's conditional proposal (>= 2). Default 16.
    penalty_moves : int
        Independence Metropolis-Hastings penalty draws per sweep from one grid (>= 1). Default 4.
    walk_moves : int
        Random-walk Metropolis penalty moves per sweep after them (sd ``walk_step_size``;
        >= 0, one solve each). Default 0 (off).
    pair_moves : int or None
        Visits per sweep that flip a bit and a sibling together (>= 0; 0 turns them off).
        Default ``None``: one per bit.
    joint_moves : int
        Moves per sweep that flip one bit (drawn uniformly) and redraw the penalty from its
        grid at the flipped bits, together (>= 0; 0 turns them off; each costs
        ``grid_size + 1`` solves). Default 0 (off): exact, but in the runs measured they did not
        make a chain trapped near penalty 0 rarer (benchmarks/README.md).
    init : {"all_off", "prior"}
        How to start a chain without explicit ``init_params``. Default ``"prior"``: chains
        start overdispersed, so that their disagreement can show.
    anneal : float
        Share in [0, 1] of the warm-up spent annealing the likelihood (see :meth:`_temperature`).
        Default 0.5.
    restart_mass : float
        In [0, 1): a chain whose region holds provably less than this share of the posterior
        at a warm-up check is restarted from another chain (module docstring, item 6; 0 turns
        restarts off). Default 1e-3, well below the Monte Carlo error of an
        estimate from 400 effective draws.
    walk_step_size : float
        Standard deviation of the random-walk penalty move, used only for penalty priors
        without ``cdf``/``icdf`` (the command line has no flag for it).

    Examples
    --------
    >>> mcmc = MCMC(GibbsSweep(), num_warmup=200, num_samples=2000, num_chains=4)  # doctest: +SKIP
    >>> mcmc.run(jax.random.key(0), mdp, demonstrations, beta=1.0)  # doctest: +SKIP
    """

    moves_rationality = True
    moves_task_penalties = True

    def __init__(
        self,
        model=bicrl_model,
        grid_size: int = 16,
        penalty_moves: int = 4,
        walk_moves: int = 0,
        pair_moves: int | None = None,
        joint_moves: int = 0,
        init: str = "prior",
        anneal: float = 0.5,
        restart_mass: float = 1e-3,
        walk_step_size: float = 1.0,
    ):
        # flip_ratio is Grid Walk's: a sweep visits every bit, so it keeps the frame's default unused.
        self._configure(model, step_size=walk_step_size, init=init)
        self.grid_size = penalty_grid.validate_grid_size(grid_size)
        self.penalty_moves = _count(penalty_moves, "penalty_moves", 1)
        self.walk_moves = _count(walk_moves, "walk_moves", 0)
        self.pair_moves = _count(pair_moves, "pair_moves", 0, allow_none=True)
        self.joint_moves = _count(joint_moves, "joint_moves", 0)
        anneal = float(anneal)
        if not 0.0 <= anneal <= 1.0:  # also refuses nan
            raise ValueError(f"anneal must lie in [0, 1], got {anneal}")
        self.anneal = anneal
        restart_mass = float(restart_mass)
        if not 0.0 <= restart_mass < 1.0:  # also refuses nan
            raise ValueError(f"restart_mass must lie in [0, 1), got {restart_mass}")
        self.restart_mass = restart_mass
        self._anneal_sweeps = 0
        self._check_function = None
        self._penalty_prior = None
        self._use_grid = None
        self._latent_rationality = False
        self._hierarchical_rationality = False
        self._n_demonstrators = None
        self._n_tasks = None

    def init(self, rng_key, num_warmup, init_params, model_args, model_kwargs):
        self._use_grid = None  # decided for the penalty prior found by the base class
        rationality_prior = rationality_prior_of(self._model, model_args, model_kwargs)
        self._latent_rationality = rationality_prior is not None
        self._hierarchical_rationality = rationality_scale_prior_of(self._model, model_args, model_kwargs) is not None
        # D betas (one per demonstrator) get RATIONALITY_MOVES moves each; a scalar beta, as before.
        self._n_demonstrators = None
        if rationality_prior is not None and rationality_prior.batch_shape:
            self._n_demonstrators = int(rationality_prior.batch_shape[0])
        self._anneal_sweeps = int(self.anneal * num_warmup)
        self._check_function = None
        self._n_tasks = n_tasks_of(model_kwargs)
        if self._n_tasks is not None and (self.walk_moves or self.joint_moves):
            raise ValueError("walk_moves and joint_moves are not implemented with per-task penalties: leave them at 0")
        return super().init(rng_key, num_warmup, init_params, model_args, model_kwargs)

    def _uses_grid(self) -> bool:
        if self._use_grid is None:
            # Per-task penalties: their truncated normal prior always has the quantiles.
            self._use_grid = self._n_tasks is not None or penalty_grid.has_quantiles(self._penalty_prior)
        return self._use_grid

    # ------------------------------------------------------------------ init

    def _init_chains(self, keys, init_params, model_args, model_kwargs):
        z, key_state = self._starting_points(keys, init_params, model_args, model_kwargs)
        mdp = model_args[0] if model_args else model_kwargs["mdp"]
        # With feature constraints the bits (K) and the value function's states (S) differ.
        n_chains, n_bits = z[CONSTRAINTS_SITE].shape
        n_states = mdp.n_states
        dtype = mdp.rewards.dtype
        cold_start = jnp.zeros((n_chains, n_states), dtype)
        parts = self._evaluate_one_per_chain(z, cold_start, model_args, model_kwargs)
        log_prior, log_likelihood, values = parts.log_prior, parts.log_likelihood, parts.value_function
        n_grid = self.grid_size if self._uses_grid() else 0
        log_joint = log_prior + log_likelihood
        zero = jnp.zeros(n_chains, dtype)
        return GibbsState(
            i=jnp.zeros(n_chains, jnp.int32),
            z=z,
            potential_energy=-log_joint,
            log_prior=log_prior,
            log_likelihood=log_likelihood,
            value_function=values,
            grid_values=jnp.broadcast_to(values[:, None], (n_chains, n_grid, n_states)),
            conditional_probability=jnp.zeros((n_chains, n_bits), dtype),
            accept_prob=zero,
            mean_accept_prob=zero,
            flip_rate=zero,
            pair_flip_rate=zero,
            joint_flip_rate=zero,
            penalty_accept_prob=zero,
            grid_log_likelihood=jnp.full((n_chains, n_grid), -jnp.inf, dtype),
            restarts=jnp.zeros(n_chains, jnp.int32),
            log_mass_bound=jnp.full(n_chains, jnp.nan, dtype),
            map_estimate=MapEstimate(z, -log_joint),
            rng_key=key_state,
        )

    # ------------------------------------------------------------------ one sweep

    def _sample_chains(self, states, model_args, model_kwargs):
        """One sweep of every chain (leading chain dim).

        The sweep is one ``lax.scan`` over its moves, each evaluating one point per chain:
        the shared-probability draw, S bit visits, the pair visits, K grid points,
        ``penalty_moves`` penalty draws, then each joint move's K grid points and its
        proposal. One value-iteration loop in the compiled program instead of one per kind
        of move (each costs seconds of compilation).
        """
        n_chains, n_states = states.z[CONSTRAINTS_SITE].shape
        dtype = states.value_function.dtype
        use_grid = self._uses_grid()
        n_grid = self.grid_size if use_grid else 0
        n_rationality = RATIONALITY_MOVES * (self._n_demonstrators or 1) if self._latent_rationality else 0
        # The shared scale's moves follow the betas' (none without a hierarchical rationality).
        n_scale = RATIONALITY_MOVES if self._hierarchical_rationality else 0
        n_probability = int(self._beta_prior is not None)
        n_pairs = n_states if self.pair_moves is None else self.pair_moves
        n_joint = self.joint_moves if use_grid else 0
        n_tasks = self._n_tasks
        # Per-task penalties: one re-evaluation of the current point first (the state does not keep
        # the tasks' log likelihoods), and the hyperparameters' moves after the rationality's.
        n_refresh = 1 if n_tasks else 0
        n_hyper = 2 * TASK_HYPER_MOVES if n_tasks else 0
        # Where each kind of move starts in the scan.
        start_rationality = n_refresh
        start_scale = start_rationality + n_rationality
        start_hyper = start_scale + n_scale
        start_probability = start_hyper + n_hyper
        start_bits = start_probability + n_probability
        start_pairs = start_bits + n_states
        start_grid = start_pairs + n_pairs
        start_penalty = start_grid + n_grid
        n_walk = self.walk_moves if use_grid else 0
        start_walk = start_penalty + self.penalty_moves
        start_joint = start_walk + n_walk
        n_moves = start_joint + n_joint * (n_grid + 1)
        keys = jax.vmap(lambda key: jax.random.split(key, 3), out_axes=1)(states.rng_key)
        key_order, key_moves, key_next = keys
        order = jax.vmap(lambda key: jax.random.permutation(key, n_states))(key_order)
        # Keys folded from the bits' key, which keeps the bits' order as it was.
        pair_order = jax.vmap(lambda key: jax.random.permutation(jax.random.fold_in(key, 1), n_states))(key_order)
        joint_sites = jax.vmap(
            lambda key: jax.random.randint(jax.random.fold_in(key, 2), (max(n_joint, 1),), 0, n_states)
        )(key_order)
        partners, degree = self._siblings(model_args, model_kwargs, n_states)
        move_keys = jax.vmap(lambda key: jax.random.split(key, n_moves), out_axes=1)(key_moves)
        chains = jnp.arange(n_chains)
        shared_grid = use_grid and not n_tasks
        midpoints = (
            penalty_grid.penalty_cells(self._penalty_prior, n_grid, dtype) if shared_grid else jnp.zeros((0,), dtype)
        )
        if n_tasks:
            task_of_state = jnp.argmax(model_kwargs["task_membership"], axis=-1)
            state_ids = jnp.arange(task_of_state.shape[0])
        temperature = self._temperature(states.i, dtype)

        def flip(constraints, site):
            return constraints.at[chains, site].set(1 - constraints[chains, site])

        def cell_of(penalty):
            return penalty_grid.grid_cell(self._penalty_prior, penalty, n_grid, dtype)

        def draw_from_grid(key_cell, key_within, grid_ll):
            return jax.vmap(lambda kc, kw, ll: penalty_grid.draw_from_grid(kc, kw, ll, self._penalty_prior, dtype))(
                key_cell, key_within, temperature[:, None] * grid_ll
            )

        def log_grid_density(cell, grid_ll):
            return jax.vmap(penalty_grid.log_grid_density)(temperature[:, None] * grid_ll, cell)

        def move(carry, inputs):
            z, log_prior, log_likelihood, values, grid, joint_grid, stats, task_ll = carry
            grid_ll, grid_values = grid
            joint_ll, joint_values = joint_grid
            t, key = inputs
            key_draw, key_within, key_accept = jax.vmap(lambda k: jax.random.split(k, 3), out_axes=1)(key)
            is_refresh = t < n_refresh
            is_rationality = (t >= start_rationality) & (t < start_scale)
            is_scale = (t >= start_scale) & (t < start_hyper)
            is_hyper = (t >= start_hyper) & (t < start_probability)
            is_location = is_hyper & ((t - start_hyper) % 2 == 0)
            is_spread = is_hyper & ((t - start_hyper) % 2 == 1)
            is_probability = (t >= start_probability) & (t < start_bits)
            is_bit = (t >= start_bits) & (t < start_pairs)
            is_pair = (t >= start_pairs) & (t < start_grid)
            is_grid = (t >= start_grid) & (t < start_penalty)
            is_penalty = (t >= start_penalty) & (t < start_joint)  # independence draws and walk moves
            is_walk = (t >= start_walk) & (t < start_joint)
            joint_offset = jnp.maximum(t - start_joint, 0)
            is_joint_grid = (t >= start_joint) & (joint_offset % (n_grid + 1) < n_grid)
            is_joint = (t >= start_joint) & (joint_offset % (n_grid + 1) == n_grid)
            grid_index = jnp.where(is_grid, t - start_grid, joint_offset % (n_grid + 1))
            grid_index = jnp.clip(grid_index, 0, max(n_grid - 1, 0))

            # Proposals of every kind (cheap); the move's kind picks one.
            constraints = z[CONSTRAINTS_SITE]
            site = order[chains, jnp.clip(t - start_bits, 0, n_states - 1)]
            current_bit = constraints[chains, site]
            pair_site = pair_order[chains, jnp.clip(t - start_pairs, 0, max(n_pairs - 1, 0)) % n_states]
            pair_degree = degree[pair_site]
            partner_slot = jax.vmap(lambda k, d: jax.random.randint(k, (), 0, jnp.maximum(d, 1)))(
                key_within, pair_degree
            )
            if partners is None:  # every other state: the slot counts on from the site
                partner = (pair_site + 1 + partner_slot) % n_states
            else:
                partner = partners[pair_site, partner_slot]
            pair_flipped = flip(flip(constraints, pair_site), partner)
            joint_site = joint_sites[chains, jnp.clip(joint_offset // (n_grid + 1), 0, max(n_joint - 1, 0))]
            joint_flipped = flip(constraints, joint_site)
            proposed = jnp.where(is_bit, flip(constraints, site), constraints)
            proposed = jnp.where(is_pair, pair_flipped, proposed)
            proposed = jnp.where(is_joint_grid | is_joint, joint_flipped, proposed)
            proposal = {**z, CONSTRAINTS_SITE: proposed}
            warm = values
            correction = jnp.zeros(n_chains, dtype)
            if n_rationality:
                # Warm-started at the current value function: the rewards do not change with beta.
                proposed_beta, rationality_correction = jax.vmap(propose_log_rationality)(key_draw, z[RATIONALITY_SITE])
                if self._n_demonstrators is not None:
                    # One demonstrator's beta per move, in turn (each with its own accept test):
                    # given the bits and the penalty the betas are independent.
                    moved = jnp.arange(self._n_demonstrators) == (t - start_rationality) % self._n_demonstrators
                    moved = moved & is_rationality
                    proposed_beta = jnp.where(moved, proposed_beta, z[RATIONALITY_SITE])
                    rationality_correction = jnp.sum(jnp.where(moved, rationality_correction, 0.0), axis=-1)
                    proposal[RATIONALITY_SITE] = proposed_beta
                else:
                    proposal[RATIONALITY_SITE] = jnp.where(is_rationality, proposed_beta, z[RATIONALITY_SITE])
            if n_scale:
                # key_draw serves every kind of proposal: a move uses one of them.
                proposed_scale, scale_correction = jax.vmap(propose_log_rationality)(
                    key_draw, z[RATIONALITY_SCALE_SITE]
                )
                proposal[RATIONALITY_SCALE_SITE] = jnp.where(is_scale, proposed_scale, z[RATIONALITY_SCALE_SITE])
            if n_tasks:
                location, spread = z[PENALTY_LOCATION_SITE], z[PENALTY_SPREAD_SITE]
                proposal[PENALTY_LOCATION_SITE] = jnp.where(
                    is_location, jax.vmap(propose_location)(key_draw, location, spread), location
                )
                proposed_spread, spread_correction = jax.vmap(propose_log_rationality)(key_draw, spread)
                proposal[PENALTY_SPREAD_SITE] = jnp.where(is_spread, proposed_spread, spread)
            # The move's kind is the same for every chain (t is not batched), so lax.cond runs
            # only the proposal it needs: the Beta draw's rejection loop and the penalty's
            # icdf in every bit visit cost a third of a sweep.
            if n_probability:
                proposal[CONSTRAINT_PROBABILITY_SITE] = jax.lax.cond(
                    is_probability,
                    lambda: jax.vmap(lambda k, c: conjugate_probability(k, self._beta_prior, c, dtype))(
                        key_draw, constraints
                    ),
                    lambda: z[CONSTRAINT_PROBABILITY_SITE],
                )
            if n_tasks:
                # The cells of each chain's task prior at its current hyperparameters (they do not
                # move between the grid's points and the penalty draws from it).
                # Only the grid's moves need them: lax.cond spares the other moves C x K inverse CDFs.
                cells = jax.lax.cond(
                    is_grid,
                    lambda: jax.vmap(lambda loc, sd: task_cells(loc, sd, n_grid, dtype))(location, spread),
                    lambda: jnp.zeros((n_chains, n_grid), dtype),
                )

                def task_proposal():
                    drawn, drawn_cell, log_correction = jax.vmap(
                        lambda kc, kw, ll, r, loc, sd: draw_task_penalties(kc, kw, ll, r, loc, sd, dtype)
                    )(key_draw, key_within, temperature[:, None, None] * grid_ll, z[PENALTY_SITE], location, spread)
                    # Each state starts from the value function of its own task's drawn cell.
                    warm_start = grid_values[chains[:, None], drawn_cell[:, task_of_state], state_ids[None]]
                    return drawn, jnp.asarray(log_correction, dtype), warm_start

                def no_task_proposal():
                    return z[PENALTY_SITE], jnp.zeros((n_chains, n_tasks), dtype), values

                drawn_penalty, task_correction, drawn_warm = jax.lax.cond(is_penalty, task_proposal, no_task_proposal)
                at_cell = jnp.broadcast_to(cells[:, grid_index][:, None], (n_chains, n_tasks)).astype(dtype)
                penalty = jnp.where(is_grid, at_cell, drawn_penalty)
                warm = jnp.where(is_grid, grid_values[:, grid_index], drawn_warm)
            elif use_grid:

                def penalty_proposal():
                    # Independence MH from the grid at the current bits (penalty moves), or from the
                    # grid at the flipped bits (joint moves). With the target's prior ratio (in
                    # log_ratio below) the prior of r cancels: what is left is the likelihood's error
                    # within a cell, and for a joint move the ratio of the two grids' normalisers.
                    proposal_ll = jnp.where(is_joint, joint_ll, grid_ll)
                    drawn, cell = draw_from_grid(key_draw, key_within, proposal_ll)
                    penalty_prior_ratio = self._penalty_prior.log_prob(z[PENALTY_SITE]) - self._penalty_prior.log_prob(
                        drawn
                    )
                    log_correction = log_grid_density(cell_of(z[PENALTY_SITE]), grid_ll)
                    log_correction = log_correction - log_grid_density(cell, proposal_ll)
                    warm_start = jnp.where(is_joint, joint_values[chains, cell], grid_values[chains, cell])
                    log_correction = jnp.asarray(log_correction + penalty_prior_ratio, dtype)
                    if n_walk:  # symmetric: no correction (a step out of the support has log prior -inf)
                        walked, _ = jax.vmap(lambda k, p: propose_penalty(k, p, self.step_size, 0.0, None))(
                            key_draw, z[PENALTY_SITE]
                        )
                        drawn = jnp.where(is_walk, walked, drawn)
                        log_correction = jnp.where(is_walk, 0.0, log_correction).astype(dtype)
                        warm_start = jnp.where(is_walk, values, warm_start)
                    return drawn, log_correction, warm_start

                def no_proposal():
                    return z[PENALTY_SITE], jnp.zeros(n_chains, dtype), values

                drawn_penalty, correction, drawn_warm = jax.lax.cond(
                    is_penalty | is_joint, penalty_proposal, no_proposal
                )
                at_grid_point = is_grid | is_joint_grid
                penalty = jnp.where(at_grid_point, midpoints[grid_index], drawn_penalty)
                warm = jnp.where(
                    is_grid,
                    grid_values[:, grid_index],
                    jnp.where(is_joint_grid, grid_values[:, grid_index], drawn_warm),
                )
            else:
                walked, correction = jax.vmap(
                    lambda k, p: propose_penalty(k, p, self.step_size, 0.5, self._penalty_prior)
                )(key_draw, z[PENALTY_SITE])
                penalty = jnp.where(is_penalty, walked, z[PENALTY_SITE])
            proposal[PENALTY_SITE] = penalty

            parts = self._evaluate_one_per_chain(proposal, warm, model_args, model_kwargs)
            new_log_prior, new_log_likelihood, new_values = parts.log_prior, parts.log_likelihood, parts.value_function
            moves_penalty = is_penalty | is_joint
            log_ratio = new_log_prior - log_prior + temperature * (new_log_likelihood - log_likelihood)
            log_ratio = jnp.where(moves_penalty, log_ratio + correction, log_ratio)
            if n_rationality:
                # The walk on log(beta): its Jacobian (a beta outside the prior's support has log prior -inf).
                log_ratio = jnp.where(is_rationality, log_ratio + rationality_correction, log_ratio)
            if n_scale:
                log_ratio = jnp.where(is_scale, log_ratio + scale_correction, log_ratio)
            if n_tasks:
                # The walk on log(spread): its Jacobian; the re-evaluation changes nothing.
                log_ratio = jnp.where(is_spread, log_ratio + spread_correction, log_ratio)
                log_ratio = jnp.where(is_refresh, -jnp.inf, log_ratio)
            log_ratio = jnp.where(moves_penalty & ~jnp.isfinite(new_log_prior), -jnp.inf, log_ratio)
            log_ratio = jnp.where(jnp.isnan(log_ratio), -jnp.inf, log_ratio)
            # The conjugate draw is a Gibbs step: always taken (its likelihood is unchanged).
            log_ratio = jnp.where(is_probability, jnp.inf, log_ratio)
            log_ratio = jnp.where(is_grid | is_joint_grid, -jnp.inf, log_ratio)
            # A state without siblings has no pair move.
            log_ratio = jnp.where(is_pair & (pair_degree == 0), -jnp.inf, log_ratio)
            _, accept_prob, accept = jax.vmap(lambda k, r: metropolis_accept(k, r, dtype))(key_accept, log_ratio)

            # P(C_k = 1 | rest) = sigmoid(log pi(C_k = 1) - log pi(C_k = 0)), from the bit's visit.
            conditional = stats.conditional
            log_odds_on = jnp.where(current_bit == 1, -log_ratio, log_ratio)
            conditional = jnp.where(is_bit, conditional.at[chains, site].set(jax.nn.sigmoid(log_odds_on)), conditional)
            if use_grid:
                # Per-task penalties: every task's log likelihood at the cell, shape (C, T).
                cell_ll = parts.task_log_likelihood if n_tasks else new_log_likelihood
                finite_ll = jnp.where(jnp.isnan(cell_ll), -jnp.inf, cell_ll)
                grid_ll = jnp.where(is_grid, grid_ll.at[:, grid_index].set(finite_ll), grid_ll)
                grid_values = jnp.where(is_grid, grid_values.at[:, grid_index].set(new_values), grid_values)
            if n_joint:  # (C, K, S) selects in every move otherwise, for moves that never come
                joint_ll = jnp.where(is_joint_grid, joint_ll.at[:, grid_index].set(finite_ll), joint_ll)
                joint_values = jnp.where(is_joint_grid, joint_values.at[:, grid_index].set(new_values), joint_values)
                # An accepted joint move changes the bits: its grid becomes the current one.
                taken = (is_joint & accept)[:, None]
                grid_ll = jnp.where(taken, joint_ll, grid_ll)
                grid_values = jnp.where(taken[..., None], joint_values, grid_values)
            accepted_point = (proposal, new_log_prior, new_log_likelihood, new_values)
            if n_tasks:
                # A penalty move: each task's draw has its own test; the point taken keeps the draws
                # accepted and the other tasks' penalties, log likelihoods and value functions (the
                # union has no transition between tasks, so a task's values depend on its penalty only).
                new_task_ll = parts.task_log_likelihood
                task_ratio = task_log_ratios(temperature[:, None], new_task_ll, task_ll, task_correction)
                task_info = jax.vmap(lambda k, r: metropolis_accept(k, r, dtype))(key_accept, task_ratio)
                task_accept = task_info.accept & is_penalty
                prior_change = jax.vmap(task_prior_log_probs)(location, spread, proposal[PENALTY_SITE])
                prior_change = prior_change - jax.vmap(task_prior_log_probs)(location, spread, z[PENALTY_SITE])
                mixed_task_ll = jnp.where(task_accept, new_task_ll, task_ll)
                mixed_point = (
                    {**z, PENALTY_SITE: jnp.where(task_accept, proposal[PENALTY_SITE], z[PENALTY_SITE])},
                    log_prior + jnp.sum(jnp.where(task_accept, prior_change, 0.0), axis=-1),
                    jnp.sum(mixed_task_ll, axis=-1),
                    jnp.where(task_accept[:, task_of_state], new_values, values),
                )
                accepted_point = jax.tree.map(lambda a, b: jnp.where(is_penalty, a, b), mixed_point, accepted_point)
                accept = jnp.where(is_penalty, jnp.any(task_accept, axis=-1), accept)
                accept_prob = jnp.where(is_penalty, jnp.mean(task_info.accept_prob, axis=-1), accept_prob)
                task_ll = jnp.where(accept[:, None], new_task_ll, task_ll)
                task_ll = jnp.where(is_penalty, mixed_task_ll, task_ll)
                task_ll = jnp.where(is_refresh, new_task_ll, task_ll)
            stats = _SweepCounts(
                conditional=conditional,
                flips=stats.flips + (is_bit & accept),
                pair_flips=stats.pair_flips + (is_pair & accept),
                joint_flips=stats.joint_flips + (is_joint & accept),
                bit_accept=stats.bit_accept + jnp.where(is_bit | is_pair, accept_prob, 0.0),
                penalty_accept=stats.penalty_accept + jnp.where(is_penalty, accept_prob, 0.0),
            )
            current = select(accept, accepted_point, (z, log_prior, log_likelihood, values))
            return (*current, (grid_ll, grid_values), (joint_ll, joint_values), stats, task_ll), None

        zero = jnp.zeros(n_chains, dtype)
        # Per-task penalties keep every task's log likelihood at each cell, (C, K, T).
        unset = jnp.full((n_chains, n_grid, *((n_tasks,) if n_tasks else ())), -jnp.inf, dtype)
        carry = (
            states.z,
            states.log_prior,
            states.log_likelihood,
            states.value_function,
            (unset, states.grid_values),
            (unset, states.grid_values),
            _SweepCounts(states.conditional_probability, zero, zero, zero, zero, zero),
            # Set by the sweep's first move (per-task penalties only; zero-size otherwise).
            jnp.zeros((n_chains, n_tasks or 0), dtype),
        )
        carry, _ = jax.lax.scan(move, carry, (jnp.arange(n_moves), move_keys))
        z, log_prior, log_likelihood, values, (grid_ll, grid_values), _, stats, _ = carry
        if n_tasks:  # the state's (C, K) grid: the union's log likelihood at each cell
            grid_ll = jnp.sum(grid_ll, axis=-1)
        i = states.i + 1
        potential = -(log_prior + log_likelihood)
        n_penalty = self.penalty_moves + n_walk
        accept_prob = (stats.bit_accept + stats.penalty_accept) / (n_states + n_pairs + n_penalty)
        return GibbsState(
            i=i,
            z=z,
            potential_energy=potential,
            log_prior=log_prior,
            log_likelihood=log_likelihood,
            value_function=values,
            grid_values=grid_values,
            conditional_probability=stats.conditional,
            accept_prob=accept_prob,
            mean_accept_prob=running_mean(states.mean_accept_prob, accept_prob, i),
            flip_rate=stats.flips / n_states,
            pair_flip_rate=stats.pair_flips / max(n_pairs, 1),
            joint_flip_rate=stats.joint_flips / max(n_joint, 1),
            penalty_accept_prob=stats.penalty_accept / n_penalty,
            grid_log_likelihood=grid_ll,
            restarts=states.restarts,
            log_mass_bound=states.log_mass_bound,
            map_estimate=update_map(states.map_estimate, z, potential),
            rng_key=key_next,
        )

    # ------------------------------------------------------------------ restarts (item 6)

    def chain_check_steps(self, num_warmup: int) -> tuple[int, ...]:
        """After how many sweeps :class:`~bicrl.samplers.chunked.ChunkedMCMC` calls :meth:`check_chains`.

        The annealing's end, then halfway from there to the warm-up's end; none with
        ``restart_mass=0``, a penalty prior without a grid, a latent rationality or per-task penalties.
        """
        if not self.restart_mass or not self._uses_grid() or self._latent_rationality or self._n_tasks:
            return ()
        end_of_annealing = max(int(self.anneal * num_warmup), 1)
        checks = {end_of_annealing, (end_of_annealing + num_warmup) // 2}
        return tuple(sorted(step for step in checks if 0 < step < num_warmup))

    def check_chains(self, states: GibbsState) -> GibbsState:
        """Restart the chains whose region provably holds almost no posterior mass (module docstring, item 6).

        Parameters
        ----------
        states : GibbsState
            Every chain's state, leading chain dim C >= 2, after a sweep.

        Returns
        -------
        GibbsState
            A chain whose bound is below ``log(restart_mass)`` takes the state of a chain
            drawn uniformly from those that stay (a key folded from its own key draws it), except
            its key, ``map_estimate``, ``restarts`` (one more) and ``log_mass_bound`` (the
            smaller of its old one and this check's).
        """
        if self._check_function is None:
            self._check_function = jax.jit(self._check_chains)
        return self._check_function(states)

    def _check_chains(self, states):
        z = states.z
        bits_log_prior = restarts.log_bits_prior(
            z[CONSTRAINTS_SITE], self._beta_prior, states.log_prior, self._penalty_prior.log_prob(z[PENALTY_SITE])
        )
        bound = restarts.log_mass_bounds(states.log_likelihood, states.grid_log_likelihood, bits_log_prior)
        source, trapped = restarts.restart_sources(states.rng_key, bound, self.restart_mass)
        moved = jax.tree.map(lambda x: x[source], states)
        return moved._replace(
            restarts=states.restarts + trapped,
            log_mass_bound=jnp.fmin(states.log_mass_bound, bound),
            map_estimate=states.map_estimate,
            rng_key=states.rng_key,
        )

    def _siblings(self, model_args, model_kwargs, n_states):
        """``(partners, degree)`` of :func:`sibling_states` for the run's MDP, as constants.

        The MDP of a run is a constant of the compiled sweep; a traced one (an MDP passed
        as a jitted argument) gives every state every other state as partner instead, which
        is valid but proposes mostly pairs the data do not couple.
        """
        if model_kwargs.get("features") is not None:
            # Feature bits: every other feature is a partner (n_states is then K). Siblings are
            # states; which features the data couple depends on the layout, and with the few
            # features a layout has, every pair is few enough to propose uniformly.
            return None, jnp.full(n_states, n_states - 1, jnp.int32)
        mdp = model_args[0] if model_args else model_kwargs["mdp"]
        if model_kwargs.get("constraint_on") == "state_action":
            partners, degree = same_state_partners(mdp.n_states, mdp.n_actions)
            return jnp.asarray(partners), jnp.asarray(degree)
        if isinstance(mdp.next_state, jax.core.Tracer) or isinstance(mdp.prob, jax.core.Tracer):
            return None, jnp.full(n_states, n_states - 1, jnp.int32)
        partners, degree = sibling_states(mdp.next_state, mdp.prob)
        return jnp.asarray(partners), jnp.asarray(degree)

    def _temperature(self, sweeps_done, dtype):
        """Likelihood temperature of the next sweep, shape (C,): 1 after the annealed warm-up.

        During the first ``anneal * num_warmup`` sweeps it rises geometrically from 1e-3 to 1,
        so that chains started across the prior settle into the posterior's modes in
        proportion to their mass instead of freezing in the first one they meet (a chain
        started on the ridge, a penalty near the nominal reward with dozens of bits on,
        otherwise stays there for thousands of sweeps). Warm-up draws are discarded, so the
        kept draws target the posterior exactly.
        """
        if self._anneal_sweeps == 0:
            return jnp.ones(sweeps_done.shape, dtype)
        progress = jnp.minimum(sweeps_done.astype(dtype) / self._anneal_sweeps, 1.0)
        return jnp.asarray(10.0, dtype) ** (-3.0 * (1.0 - progress))

    def get_diagnostics_str(self, state):
        return (
            f"flip rate {float(state.flip_rate):.2f}, pair flips {float(state.pair_flip_rate):.2f}, "
            f"joint {float(state.joint_flip_rate):.2f}, penalty acc. {float(state.penalty_accept_prob):.2f}"
        )
