"""NumPyro's HMC-based kernels for discrete sites (DiscreteHMCGibbs, MixedHMC) on the BICRL model.

:class:`HMCAdapter` wraps such a kernel, unchanged, so that it follows the conventions of
the bicrl kernels:

- **the same start**: without explicit ``init_params`` a chain starts from
  :func:`~bicrl.samplers.initialization.initial_latent_values` of the same key split as
  :class:`~bicrl.samplers.GridWalk` (so one seed gives one start for every kernel), and
  explicit ``init_params`` are *constrained* values, converted here to the unconstrained
  space the HMC block works in (``biject_to(support).inv``);
- **the model's log joint**: ``potential_energy`` is minus the model's log joint at the
  constrained point (the HMC block's own potential lives in unconstrained space and
  includes ``log |det J|``, which is added back), ``accept_prob`` the HMC acceptance
  probability, ``num_steps`` the leapfrog steps of the last iteration;
- **MAP tracking**: ``map_estimate`` (a :class:`~bicrl.samplers.metropolis.MapEstimate`),
  the highest log-joint state visited, as in Grid Walk's state.

The gradient of the log joint with respect to the penalty goes through value iteration
by the implicit (``custom_vjp``) derivative of :mod:`bicrl.model.implicit_planning`;
only reverse mode is used (NUTS and HMC's default), never forward mode.

NumPyro's Gibbs-type kernels refuse ``chain_method="vectorized"``; run several chains
with ``chain_method=jax.vmap`` (see :mod:`bicrl.samplers.registry`).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from numpyro import handlers
from numpyro.distributions.transforms import biject_to
from numpyro.infer import HMC, NUTS, DiscreteHMCGibbs, MixedHMC
from numpyro.infer.mcmc import MCMCKernel

from bicrl.model.bicrl_model import CONSTRAINTS_SITE, bicrl_model
from bicrl.samplers.initialization import initial_latent_values, validate_init_strategy
from bicrl.samplers.metropolis import MapEstimate, update_map

__all__ = ["HMCAdapter", "HMCAdapterState", "discrete_hmc_gibbs", "mixed_hmc", "continuous_transforms"]


class HMCAdapterState(NamedTuple):
    inner: Any
    z: dict
    potential_energy: jnp.ndarray
    accept_prob: jnp.ndarray
    num_steps: jnp.ndarray
    map_estimate: MapEstimate


HMCAdapterState.__doc__ = """State of :class:`HMCAdapter`.

 - **inner** - the wrapped kernel's state (its own ``rng_key`` included).
 - **z** - the wrapped kernel's sample field: discrete sites as they are, continuous sites
   unconstrained (``postprocess_fn`` constrains them).
 - **potential_energy** - minus the model's log joint at the constrained point.
 - **accept_prob** - the HMC (or NUTS) acceptance probability of the last iteration.
 - **num_steps** - leapfrog steps of the last iteration (each one gradient of the log joint).
 - **map_estimate** - :class:`~bicrl.samplers.metropolis.MapEstimate`, the highest
   log-joint (constrained) state visited.
"""


def continuous_transforms(model, model_args, model_kwargs) -> dict:
    """``site -> biject_to(support)`` for the model's continuous latent sites (a seeded trace, no sampling)."""
    trace = handlers.trace(handlers.seed(model, jax.random.key(0))).get_trace(*model_args, **model_kwargs)
    return {
        name: biject_to(site["fn"].support)
        for name, site in trace.items()
        if site["type"] == "sample" and not site["is_observed"] and not site["fn"].support.is_discrete
    }


class HMCAdapter(MCMCKernel):
    """A NumPyro HMC-type kernel with bicrl's starting points, constrained log joint and MAP.

    Parameters
    ----------
    kernel : DiscreteHMCGibbs or MixedHMC
        Built on :func:`~bicrl.model.bicrl_model` (see :func:`discrete_hmc_gibbs`, :func:`mixed_hmc`).
    init : {"all_off", "prior"}
        How to start a chain without explicit ``init_params``.
    """

    sample_field = "z"

    def __init__(self, kernel, init: str = "all_off"):
        if not isinstance(kernel, MCMCKernel):
            raise ValueError(f"kernel must be a numpyro MCMCKernel, got {type(kernel).__name__}")
        self.inner = kernel
        self.init_strategy = validate_init_strategy(init)
        self._transforms = None
        self._constrain = None

    @property
    def model(self):
        return self.inner.model

    @property
    def builds_trees(self) -> bool:
        """Whether the continuous sites move by NUTS, whose ``num_steps`` give a tree depth."""
        return isinstance(getattr(self.inner, "inner_kernel", None), NUTS)

    def init(self, rng_key, num_warmup, init_params, model_args, model_kwargs):
        model_kwargs = {} if model_kwargs is None else model_kwargs
        # The same split as GridWalk's, so that one key gives one start for every kernel.
        key_init, key_inner = jax.random.split(rng_key)
        if init_params is None:
            init_params = initial_latent_values(key_init, self.model, model_args, model_kwargs, self.init_strategy)
        self._transforms = continuous_transforms(self.model, model_args, model_kwargs)
        unconstrained = {
            name: self._transforms[name].inv(jnp.asarray(value)) if name in self._transforms else jnp.asarray(value)
            for name, value in init_params.items()
        }
        unconstrained[CONSTRAINTS_SITE] = unconstrained[CONSTRAINTS_SITE].astype(jnp.int32)
        inner = self.inner.init(key_inner, num_warmup, unconstrained, model_args, model_kwargs)
        self._constrain = self.inner.postprocess_fn(model_args, model_kwargs)
        potential_energy = self._potential_energy(inner)
        return HMCAdapterState(
            inner=inner,
            z=inner.z,
            potential_energy=potential_energy,
            accept_prob=jnp.zeros_like(potential_energy),
            num_steps=jnp.zeros((), jnp.int32),
            map_estimate=MapEstimate(self._constrain(inner.z), potential_energy),
        )

    def _potential_energy(self, inner):
        """Minus the model's log joint in constrained space: the HMC potential plus log |det J|."""
        hmc_state = inner.hmc_state
        log_jacobian = sum(
            (
                jnp.sum(transform.log_abs_det_jacobian(hmc_state.z[name], transform(hmc_state.z[name])))
                for name, transform in self._transforms.items()
            ),
            start=jnp.zeros((), hmc_state.potential_energy.dtype),
        )
        return hmc_state.potential_energy + log_jacobian

    def sample(self, state, model_args, model_kwargs):
        inner = self.inner.sample(state.inner, model_args, model_kwargs)
        potential_energy = self._potential_energy(inner)
        return HMCAdapterState(
            inner=inner,
            z=inner.z,
            potential_energy=potential_energy,
            accept_prob=inner.hmc_state.accept_prob,
            num_steps=jnp.asarray(inner.hmc_state.num_steps, jnp.int32),
            map_estimate=update_map(state.map_estimate, self._constrain(inner.z), potential_energy),
        )

    def postprocess_fn(self, model_args, model_kwargs):
        return self.inner.postprocess_fn(model_args, model_kwargs)

    def get_diagnostics_str(self, state):
        return self.inner.get_diagnostics_str(state.inner)


def discrete_hmc_gibbs(model=bicrl_model, modified: bool = False, init: str = "all_off") -> HMCAdapter:
    """``DiscreteHMCGibbs(NUTS(model), modified=modified)``, adapted (see :class:`HMCAdapter`).

    Each iteration sweeps every constraint bit in a random order (Gibbs from the exact
    two-point conditional, or with ``modified=True`` the Metropolised Gibbs proposal that
    always proposes the other value; one log-joint evaluation per bit), then takes one NUTS
    step on the continuous sites given the bits.

    Raises
    ------
    ValueError
        Unless ``modified`` is True or False.
    """
    if not isinstance(modified, bool):
        raise ValueError(f"modified must be True or False, got {modified!r}")
    return HMCAdapter(DiscreteHMCGibbs(NUTS(model), modified=modified), init=init)


def mixed_hmc(model=bicrl_model, num_discrete_updates: int | None = None, init: str = "all_off") -> HMCAdapter:
    """``MixedHMC(HMC(model))`` (it rejects NUTS), adapted (see :class:`HMCAdapter`).

    Each iteration interleaves ``num_discrete_updates`` (default: the number of bits)
    Metropolis updates of single bits with HMC sub-trajectories on the continuous sites
    (Zhou 2020, "Mixed Hamiltonian Monte Carlo for mixed discrete and continuous variables").
    """
    if num_discrete_updates is not None and (
        isinstance(num_discrete_updates, bool) or not isinstance(num_discrete_updates, int) or num_discrete_updates < 1
    ):
        raise ValueError(f"num_discrete_updates must be an integer >= 1, got {num_discrete_updates!r}")
    return HMCAdapter(MixedHMC(HMC(model), num_discrete_updates=num_discrete_updates), init=init)
