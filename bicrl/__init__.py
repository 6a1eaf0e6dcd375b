"""bicrl: Bayesian inverse constrained reinforcement learning on NumPyro/JAX.

Infers, from demonstrations, a posterior over the constraint states of an MDP and the
penalty for entering one (Papadimitriou, Anwar & Brown, "Bayesian Inverse Constrained
Reinforcement Learning").

Computations run in JAX's default float32 unless ``jax.config.update("jax_enable_x64", True)``
is called before any array is created (the exact-posterior tests do so).
"""

__version__ = "0.1.0"
