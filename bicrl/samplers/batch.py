"""Grid Walk on a batch of independent BICRL problems, compiled once.

The problems share an MDP's structure (``next_state``, ``prob``, ``terminal``, ``gamma``)
and differ in their demonstrations, optionally their nominal rewards, their starting
points and their keys: the independent layouts of the paper's Table 1, the repeats of its
Figures 2 and 4, the rounds of active learning. One chain per problem: the per-chain step
of :class:`~bicrl.samplers.GridWalk` (its own ``init`` and ``sample``) runs in a
``lax.scan``, mapped over the problems inside one jitted function (compiled once per
shape) instead of one :class:`numpyro.infer.MCMC` compilation per problem. With the same
key, data and start, a problem's draws are those of
:func:`bicrl.samplers.run.run_grid_walk` (the same key handling and the same step).

Two ways over the problems: ``method="map"`` (default) runs them one after another with
``lax.map``; ``method="vmap"`` vectorises them. On CPU the map is the faster (figures in
``benchmarks/README.md``): a vmapped value iteration sweeps every member until the
slowest converges, and a warm-started solve after a penalty move takes many more sweeps
than after a bit flip. ``vmap`` is for accelerators, where width is cheap.

Padding
-------
``vmap`` needs one demonstration length, so shorter problems are padded with pairs
``(g, 0)`` at a terminal state ``g``. The planner gives a terminal state no future,
``Q(g, a) = R'(g)`` for every action whatever ``(C, r_p)``, so each such pair has the
Boltzmann log-likelihood ``-log A`` exactly, for every ``(C, r_p)`` and ``beta``: the
posterior (and every Metropolis ratio) is unchanged and the log joint shifts by the
constant ``-n_pad log A``, which :func:`grid_walk_batch_sampler` adds back to every log
joint it reports. An MDP without a terminal state cannot be padded: its problems must
then have equal lengths.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from bicrl.model.bicrl_model import CONSTRAINTS_SITE, PENALTY_SITE, bicrl_model
from bicrl.model.demonstrations import Demonstrations, validate_demonstrations
from bicrl.model.mdp import TabularMDP
from bicrl.model.problem import model_keyword_arguments
from bicrl.samplers.grid_walk import GridWalk, GridWalkState
from bicrl.samplers.restore import is_key
from bicrl.samplers.run_settings import validate_seed

__all__ = [
    "BatchRun",
    "PaddedDemonstrations",
    "grid_walk_batch_sampler",
    "keys_from_seeds",
    "pad_demonstrations",
    "padding_log_likelihood",
]

BATCH_METHODS = ("map", "vmap")
PADDING_ACTION = 0
PADDING_TRAJECTORY = -1


class PaddedDemonstrations(NamedTuple):
    """Demonstrations of ``B`` problems stacked to one length ``N``.

    Attributes
    ----------
    demonstrations : Demonstrations
        ``state``, ``action``, ``trajectory`` of shape (B, N); padding pairs sit at a
        terminal state with action 0 and trajectory id -1, after each problem's own pairs.
    n_pairs : ndarray, shape (B,), int
        Each problem's own number of pairs.
    n_padding : ndarray, shape (B,), int
        Padding pairs of each problem (``N - n_pairs``).
    """

    demonstrations: Demonstrations
    n_pairs: np.ndarray
    n_padding: np.ndarray


class BatchRun(NamedTuple):
    """Output of a batch of Grid-Walk chains, one chain per problem.

    Attributes
    ----------
    samples : dict
        Site -> draws with leading dims (B, num_samples): ``constraints`` int32
        (B, num_samples, S), ``penalty`` (B, num_samples), and ``constraint_probability``
        under a Beta prior.
    log_joint : Array, shape (B, num_samples)
        Log joint of each draw for the problem's own (unpadded) demonstrations.
    accept_prob : Array, shape (B, num_samples)
        Metropolis acceptance probability of each step.
    map_trace : dict or None
        With ``track_map``: site -> the running MAP estimate after each step, leading dims
        (B, num_samples) (the paper's Figure 2 scores it at every iteration).
    map_estimate : dict
        Site -> the highest log-joint state each chain visited, leading dim B.
    map_log_joint : Array, shape (B,)
        Its log joint (unpadded problem).
    last_state : GridWalkState
        The chains' last states (leading dim B; energies of the padded problems), to
        continue from.
    n_pairs, n_padding : ndarray, shape (B,), int
        As in :class:`PaddedDemonstrations`.
    """

    samples: dict
    log_joint: jnp.ndarray
    accept_prob: jnp.ndarray
    map_trace: dict | None
    map_estimate: dict
    map_log_joint: jnp.ndarray
    last_state: GridWalkState
    n_pairs: np.ndarray
    n_padding: np.ndarray


def padding_log_likelihood(mdp: TabularMDP, n_padding) -> np.ndarray:
    """Log-likelihood of ``n_padding`` padding pairs: ``-n_padding * log A`` (any ``C``, ``r_p``, ``beta``).

    Parameters
    ----------
    mdp : TabularMDP
    n_padding : array_like of int

    Returns
    -------
    ndarray
        The same shape as ``n_padding``.
    """
    return -np.asarray(n_padding, dtype=np.float64) * np.log(mdp.n_actions)


def pad_demonstrations(demonstrations: Sequence[Demonstrations], mdp: TabularMDP, length: int | None = None):
    """Validate each problem's demonstrations and stack them, padded at a terminal state.

    Parameters
    ----------
    demonstrations : sequence of Demonstrations
        One per problem, each with ``(N_b,)`` fields.
    mdp : TabularMDP
        The shared MDP structure.
    length : int, optional
        Pad every problem to this many pairs (>= the longest); default the longest. A
        fixed ``length`` lets calls with growing data reuse one compilation.

    Returns
    -------
    PaddedDemonstrations

    Raises
    ------
    ValueError
        On an empty sequence, demonstrations that do not fit ``mdp``, a ``length``
        shorter than a problem, or padding needed on an MDP without terminal states.
    """
    if isinstance(demonstrations, Demonstrations) or len(demonstrations) == 0:
        raise ValueError("demonstrations must be a non-empty sequence of Demonstrations, one per problem")
    checked = []
    for index, problem in enumerate(demonstrations):
        try:
            checked.append(validate_demonstrations(problem, mdp))
        except ValueError as error:
            raise ValueError(f"demonstrations[{index}]: {error}") from error
    n_pairs = np.asarray([problem.n_pairs for problem in checked], dtype=np.int64)
    longest = int(n_pairs.max())
    if length is None:
        length = longest
    elif isinstance(length, bool) or not isinstance(length, (int, np.integer)) or length < longest:
        raise ValueError(f"length must be an integer >= the longest problem ({longest} pairs), got {length!r}")
    length = int(length)
    n_padding = length - n_pairs
    terminal_states = np.flatnonzero(np.asarray(mdp.terminal))
    if np.any(n_padding > 0) and terminal_states.size == 0:
        raise ValueError(
            "demonstrations: problems of different lengths need padding at a terminal state, "
            f"but the MDP has none (lengths {sorted(set(n_pairs.tolist()))})"
        )
    padding_state = int(terminal_states[0]) if terminal_states.size else 0

    def stack(field: str, fill: int) -> jnp.ndarray:
        rows = [
            np.concatenate([np.asarray(getattr(problem, field)), np.full(int(pad), fill)])
            for problem, pad in zip(checked, n_padding, strict=True)
        ]
        return jnp.asarray(np.stack(rows), jnp.int32)

    stacked = Demonstrations(
        state=stack("state", padding_state),
        action=stack("action", PADDING_ACTION),
        trajectory=stack("trajectory", PADDING_TRAJECTORY),
    )
    return PaddedDemonstrations(stacked, n_pairs, n_padding)


def keys_from_seeds(seeds) -> jnp.ndarray:
    """``jax.random.key(seed)`` of each seed, stacked: shape (B,) (the keys :func:`run_grid_walk` uses).

    Raises
    ------
    ValueError
        For no seeds, or a seed outside ``[0, MAX_SEED]`` (naming it, ``seeds[i]``).
    """
    seeds = list(seeds)
    if not seeds:
        raise ValueError("seeds must be a non-empty sequence of integers")
    seeds = [validate_seed(seed, f"seeds[{index}]") for index, seed in enumerate(seeds)]
    return jnp.stack([jax.random.key(seed) for seed in seeds])


def _validate_keys(rng_keys, n_problems: int):
    rng_keys = jnp.asarray(rng_keys) if not isinstance(rng_keys, jax.Array) else rng_keys
    if not is_key(rng_keys) or rng_keys.shape != (n_problems,):
        raise ValueError(
            f"rng_keys must be a batch of {n_problems} typed jax.random keys (shape ({n_problems},)), "
            f"got dtype {rng_keys.dtype} and shape {rng_keys.shape}"
        )
    return rng_keys


def _validate_rewards(rewards, mdp: TabularMDP, n_problems: int):
    if rewards is None:
        return jnp.broadcast_to(mdp.rewards, (n_problems, mdp.n_states))
    array = np.asarray(rewards, dtype=np.float64)
    if array.shape != (n_problems, mdp.n_states):
        raise ValueError(f"rewards must have shape ({n_problems}, {mdp.n_states}), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError("rewards must be finite (no NaN or inf)")
    return jnp.asarray(array, mdp.rewards.dtype)


def _validate_init_params(init_params, mdp: TabularMDP, n_problems: int):
    if init_params is None:
        return None
    if not isinstance(init_params, dict) or not {CONSTRAINTS_SITE, PENALTY_SITE} <= set(init_params):
        raise ValueError(f"init_params must be a dict with {CONSTRAINTS_SITE!r} and {PENALTY_SITE!r}")
    checked = {}
    for name, value in init_params.items():
        array = np.asarray(value)
        expected = (n_problems, mdp.n_states) if name == CONSTRAINTS_SITE else (n_problems,)
        if array.shape != expected:
            raise ValueError(
                f"init_params[{name!r}] must have shape {expected} (leading problem dim), got {array.shape}"
            )
        if name == CONSTRAINTS_SITE:
            if not np.all((array == 0) | (array == 1)):
                raise ValueError(f"init_params[{name!r}] must hold 0/1 values")
            checked[name] = jnp.asarray(array, jnp.int32)
        else:
            if not np.all(np.isfinite(array.astype(np.float64))):
                raise ValueError(f"init_params[{name!r}] must be finite")
            checked[name] = jnp.asarray(array, mdp.rewards.dtype)
    return checked


def grid_walk_batch_sampler(
    mdp: TabularMDP,
    *,
    num_samples: int = 4000,
    beta: float = 1.0,
    penalty_prior=None,
    constraint_prior=None,
    flip_ratio: float = 20.0,
    step_size: float = 1.0,
    init: str = "all_off",
    track_map: bool = False,
    method: str = "map",
) -> Callable[..., BatchRun]:
    """A function that runs one Grid-Walk chain on each of a batch of problems on ``mdp``'s structure.

    The settings are fixed here; the returned function compiles once per batch shape
    ``(B, N)`` and reuses the compilation across calls (pad to a fixed ``length`` to keep
    one shape while data grow).

    Parameters
    ----------
    mdp : TabularMDP
        Shared structure and default nominal rewards.
    num_samples : int
        Steps (= kept draws) per chain, no warm-up (the paper's 4000).
    beta, penalty_prior, constraint_prior
        Model arguments (see :func:`~bicrl.model.bicrl_model`).
    flip_ratio, step_size, init
        :class:`~bicrl.samplers.GridWalk` settings.
    track_map : bool
        Also record the running MAP estimate after every step (``BatchRun.map_trace``).
    method : {"map", "vmap"}
        Problems one after another (``lax.map``, the faster on CPU) or vectorised.

    Returns
    -------
    callable
        ``sample(rng_keys, demonstrations, *, rewards=None, init_params=None, length=None)
        -> BatchRun`` with ``rng_keys`` a (B,) batch of typed keys (see
        :func:`keys_from_seeds`), ``demonstrations`` a sequence of B Demonstrations,
        ``rewards`` optional per-problem nominal rewards (B, S), ``init_params`` optional
        starting values with a leading problem dim (``constraints`` (B, S), ``penalty``
        (B,)), ``length`` the padded length (see :func:`pad_demonstrations`).

    Raises
    ------
    ValueError
        Naming the argument, here or in the returned function, before anything is compiled.
    """
    if isinstance(num_samples, bool) or not isinstance(num_samples, (int, np.integer)) or num_samples < 1:
        raise ValueError(f"num_samples must be an integer >= 1, got {num_samples!r}")
    num_samples = int(num_samples)
    if not isinstance(mdp, TabularMDP):
        raise ValueError(f"mdp must be a TabularMDP, got {type(mdp).__name__}")
    model_kwargs = model_keyword_arguments(beta, penalty_prior, constraint_prior)
    kernel = GridWalk(bicrl_model, flip_ratio=flip_ratio, step_size=step_size, init=init)
    track_map = bool(track_map)
    if method not in BATCH_METHODS:
        raise ValueError(f"method must be one of {BATCH_METHODS}, got {method!r}")

    def init_one(rng_key, demonstrations, rewards, init_params):
        model_args = (mdp._replace(rewards=rewards), demonstrations)
        # The key goes to GridWalk.init unsplit, as numpyro's MCMC hands it over for one chain.
        return kernel.init(rng_key, 0, init_params, model_args, model_kwargs)

    def run_one(state, demonstrations, rewards):
        model_args = (mdp._replace(rewards=rewards), demonstrations)

        def step(state, _):
            state = kernel.sample(state, model_args, model_kwargs)
            record = (state.z, state.potential_energy, state.accept_prob)
            return state, record + ((state.map_estimate.z,) if track_map else ())

        return lax.scan(step, state, None, length=num_samples)

    # Initialisation and sampling are compiled apart (as numpyro's MCMC does), so that a start
    # of zero density is refused on the host before the chains run.
    batched_init = {
        False: jax.jit(_over_problems(lambda key, demos, rewards: init_one(key, demos, rewards, None), method)),
        True: jax.jit(_over_problems(init_one, method)),
    }
    batched_run = jax.jit(_over_problems(run_one, method))

    def sample(rng_keys, demonstrations, *, rewards=None, init_params=None, length=None) -> BatchRun:
        padded = pad_demonstrations(demonstrations, mdp, length)
        n_problems = padded.n_pairs.size
        rng_keys = _validate_keys(rng_keys, n_problems)
        rewards_batch = _validate_rewards(rewards, mdp, n_problems)
        init_batch = _validate_init_params(init_params, mdp, n_problems)
        arguments = (rng_keys, padded.demonstrations, rewards_batch)
        if init_batch is None:
            state = batched_init[False](*arguments)
        else:
            state = batched_init[True](*arguments, init_batch)
        _check_finite_starts(state.potential_energy)
        last_state, records = batched_run(state, padded.demonstrations, rewards_batch)
        shift = jnp.asarray(-padding_log_likelihood(mdp, padded.n_padding), mdp.rewards.dtype)
        samples, potential_energy, accept_prob = records[:3]
        return BatchRun(
            samples=samples,
            log_joint=shift[:, None] - potential_energy,
            accept_prob=accept_prob,
            map_trace=records[3] if track_map else None,
            map_estimate=last_state.map_estimate.z,
            map_log_joint=shift - last_state.map_estimate.potential_energy,
            last_state=last_state,
            n_pairs=padded.n_pairs,
            n_padding=padded.n_padding,
        )

    return sample


def _over_problems(function, method: str):
    """``function`` of one problem's arrays -> the same over a leading problem dim of every argument."""
    if method == "vmap":
        return jax.vmap(function)
    return lambda *arguments: lax.map(lambda problem: function(*problem), arguments)


def _check_finite_starts(potential_energy) -> None:
    """Refuse starts of zero density (or a NaN log joint), as GridWalk.init does for one chain."""
    energies = np.asarray(potential_energy)
    if not np.all(np.isfinite(energies)):
        bad = np.flatnonzero(~np.isfinite(energies)).tolist()
        raise ValueError(
            f"init_params: the starting points of problems {bad} have zero posterior density or a NaN "
            "log joint; is the penalty inside its prior's support?"
        )
