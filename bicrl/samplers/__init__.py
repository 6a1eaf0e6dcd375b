"""Sampler kernels for the BICRL model."""

from bicrl.samplers.grid_walk import GridWalk, GridWalkState
from bicrl.samplers.initialization import INIT_STRATEGIES, initial_latent_values

__all__ = ["GridWalk", "GridWalkState", "INIT_STRATEGIES", "initial_latent_values"]
