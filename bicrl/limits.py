"""The limits an MDP's inputs are checked against, without JAX (file readers import them first)."""

__all__ = ["MAX_STATES", "ROW_SUM_TOLERANCE"]

# How far a transition row may sum from 1 (float rounding in users' files).
ROW_SUM_TOLERANCE = 1e-6
# The most states an MDP may have (a 4096 x 4096 grid). Building one that size takes about
# 12 GB and every sampler step solves it; the limit turns a typo (rows 10**9) into an error
# instead of an out-of-memory kill or a machine that swaps for hours.
MAX_STATES = 2**24
