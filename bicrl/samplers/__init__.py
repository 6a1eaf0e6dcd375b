"""Sampler kernels for the BICRL model.

The names below are imported when first used (PEP 562 ``__getattr__``), so that
``import bicrl.samplers.registry`` (the command line's list of kernels) imports no JAX.

How to add a kernel
-------------------
A kernel is a :class:`numpyro.infer.mcmc.MCMCKernel` in a module of its own, built on the
shared Metropolis core (:mod:`bicrl.samplers.metropolis`); its constructor's keyword
parameters after ``model`` are its settings and their defaults, and it validates them.
Then one entry of :data:`bicrl.samplers.registry.KERNELS` names it, for example
``"toy": KernelSpec(summary=..., constructor="bicrl.samplers.toy:ToyWalk", vectorized=False,
default_warmup=0, hmc=False, solves=lambda n_states, settings, mean_num_steps, beta_prior: 1.0)``
(``solves``, its cost per iteration, is what ``bicrl compare`` divides by), and
``bicrl infer --sampler toy`` runs it (``init`` gets
``init_params=None`` there: the kernel draws its start with
:func:`~bicrl.samplers.initialization.initial_latent_values`). A toy kernel (a penalty
random walk; the bits stay where they start):

>>> from typing import NamedTuple
>>> import jax, jax.numpy as jnp
>>> from numpyro.infer.util import log_density
>>> from bicrl.model import bicrl_model
>>> from bicrl.samplers.initialization import initial_latent_values
>>> from bicrl.samplers.metropolis import MetropolisKernel, metropolis_accept, select
>>> class ToyState(NamedTuple):
...     i: jnp.ndarray
...     z: dict
...     potential_energy: jnp.ndarray
...     accept_prob: jnp.ndarray
...     rng_key: jnp.ndarray
>>> class ToyWalk(MetropolisKernel):
...     def __init__(self, model=bicrl_model, step_size: float = 1.0, init: str = "all_off"):
...         self._configure(model, step_size=step_size, init=init)
...     def _log_joint(self, z, model_args, model_kwargs):
...         log_joint, _ = log_density(self.model, model_args, model_kwargs, z)
...         return jnp.where(z["penalty"] <= 0, log_joint, -jnp.inf)  # the prior's support
...     def init(self, rng_key, num_warmup, init_params, model_args, model_kwargs):
...         key_init, key_state = jax.random.split(rng_key)
...         if init_params is None:
...             init_params = initial_latent_values(key_init, self.model, model_args, model_kwargs, self.init_strategy)
...         energy = -self._log_joint(init_params, model_args, model_kwargs)
...         return ToyState(jnp.zeros((), jnp.int32), init_params, energy, jnp.zeros_like(energy), key_state)
...     def sample(self, state, model_args, model_kwargs):
...         key_noise, key_accept, key_next = jax.random.split(state.rng_key, 3)
...         noise = self.step_size * jax.random.normal(key_noise)
...         proposal = {**state.z, "penalty": state.z["penalty"] + noise}
...         log_joint = self._log_joint(proposal, model_args, model_kwargs)
...         test = metropolis_accept(key_accept, log_joint + state.potential_energy, log_joint.dtype)
...         energy = jnp.where(test.accept, -log_joint, state.potential_energy)
...         return ToyState(state.i + 1, select(test.accept, proposal, state.z), energy, test.accept_prob, key_next)
>>> from bicrl.model import gridworld, make_demonstrations
>>> env = gridworld(2, 2, goal=[(0, 0)], start=[(1, 1)], true_constraints=[(0, 1)], true_penalty=-5.0)
>>> demos = make_demonstrations([3, 2, 1], [0, 0, 2], n_states=4, n_actions=env.mdp.n_actions)
>>> kernel = ToyWalk(step_size=0.5)
>>> state = kernel.init(jax.random.key(0), 0, None, (env.mdp, demos), {})
>>> state = kernel.sample(state, (env.mdp, demos), {})
>>> int(state.i), bool(jnp.isfinite(state.potential_energy)), kernel.get_diagnostics_str(state)
(1, True, '')
"""

from bicrl.lazy_exports import lazy_exports

__all__ = [
    "GridWalk",
    "GridWalkState",
    "HMCAdapter",
    "INIT_STRATEGIES",
    "InformedFlip",
    "InformedMultiFlip",
    "InformedState",
    "KERNELS",
    "KERNEL_NAMES",
    "ReplicaExchange",
    "RunSettings",
    "TemperedState",
    "build_kernel",
    "chain_method",
    "discrete_hmc_gibbs",
    "initial_latent_values",
    "kernel_run_settings",
    "make_run_settings",
    "mixed_hmc",
    "run_sampler",
]

_MODULE_OF = {
    "GridWalk": "grid_walk",
    "GridWalkState": "grid_walk",
    "HMCAdapter": "hmc_kernels",
    "discrete_hmc_gibbs": "hmc_kernels",
    "mixed_hmc": "hmc_kernels",
    "InformedFlip": "informed",
    "InformedMultiFlip": "multiflip",
    "InformedState": "informed",
    "INIT_STRATEGIES": "initialization",
    "initial_latent_values": "initialization",
    "KERNELS": "registry",
    "KERNEL_NAMES": "registry",
    "build_kernel": "registry",
    "chain_method": "registry",
    "kernel_run_settings": "registry",
    "run_sampler": "registry",
    "RunSettings": "run_settings",
    "make_run_settings": "run_settings",
    "ReplicaExchange": "tempered",
    "TemperedState": "tempered",
}


__getattr__, __dir__ = lazy_exports(__name__, _MODULE_OF, globals(), __all__)
