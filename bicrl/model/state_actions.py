"""State-action constraints: one bit per (state, action) instead of one per state.

With ``constraint_on="state_action"`` the latent ``constraints`` holds ``S * A`` bits,
state-major (bit ``s * A + a`` is the pair ``(s, a)``), inside ``plate("state_action")``.
Taking a constrained action pays the penalty: its reward is *replaced* by ``r_p``, as a
constrained state's is,

    R'(s, a) = penalty if constraints[s, a] else R(s),

and the Bellman backup of action ``a`` uses ``R'(s, a)`` where the state case uses
``R'(s)`` (:mod:`bicrl.model.planning` takes either). The state case is the table whose
bits are equal across each state's actions: constraining every action of ``s`` is
constraining ``s``.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "ACTION_DIM",
    "CONSTRAINT_ON",
    "STATE_ACTION_DIM",
    "constrained_action_rewards",
    "n_constraint_bits",
    "same_state_partners",
    "validate_constraint_on",
]

# The plate of state-action bits (flat, state-major).
STATE_ACTION_DIM = "state_action"
# The dim of the actions once ArviZ's output unflattens the bits to (state or row, col, action).
ACTION_DIM = "action"
# What a constraint bit of the model may be about (feature bits come with ``features``).
CONSTRAINT_ON = ("state", "state_action")


def validate_constraint_on(constraint_on, features=None) -> str:
    """``constraint_on`` checked: ``"state"`` or ``"state_action"`` (the latter without features).

    Raises
    ------
    ValueError
        Naming ``constraint_on``: another value, or ``"state_action"`` with ``features``.
    """
    if not isinstance(constraint_on, str) or constraint_on not in CONSTRAINT_ON:
        raise ValueError(f"constraint_on must be one of {', '.join(CONSTRAINT_ON)}, got {constraint_on!r:.80}")
    if constraint_on == "state_action" and features is not None:
        raise ValueError('constraint_on: "state_action" with features is not implemented')
    return constraint_on


def n_constraint_bits(n_states: int, n_actions: int, constraint_on: str) -> int:
    """How many bits ``constraints`` holds: ``S``, or ``S * A`` for state-action bits."""
    return n_states * n_actions if constraint_on == "state_action" else n_states


def constrained_action_rewards(rewards, constraints, penalty):
    """The reward table ``R'(s, a) = penalty if constraints[s, a] else rewards[s]``.

    Parameters
    ----------
    rewards : Array, shape (S,)
        Nominal state rewards.
    constraints : Array, shape (S, A), int or bool
    penalty : Array, shape ()

    Returns
    -------
    Array, shape (S, A)
        In the dtype of ``rewards``.
    """
    import jax.numpy as jnp  # here, not at the top: the file readers use this module's names without JAX

    return jnp.where(constraints.astype(bool), penalty, rewards[:, None]).astype(rewards.dtype)


def same_state_partners(n_states: int, n_actions: int) -> tuple[np.ndarray, np.ndarray]:
    """Each state-action bit's partners for a pair move: the other actions of its state.

    Parameters
    ----------
    n_states, n_actions : int

    Returns
    -------
    partners : ndarray of int32, shape (S * A, max(A - 1, 1))
        ``partners[s * A + a]`` are the bits ``s * A + b``, ``b != a``, in increasing order
        (with one action, the bit itself as padding, as :func:`~bicrl.model.mdp.sibling_states` pads).
    degree : ndarray of int32, shape (S * A,)
        ``A - 1`` for every bit.
    """
    bits = np.arange(n_states * n_actions).reshape(n_states, n_actions)
    if n_actions == 1:
        return bits.astype(np.int32), np.zeros(n_states, np.int32)
    others = ~np.eye(n_actions, dtype=bool)
    # Row a of the state's block: its bits with column a left out.
    partners = np.stack([bits[:, others[action]] for action in range(n_actions)], axis=1)
    return partners.reshape(n_states * n_actions, n_actions - 1).astype(np.int32), np.full(
        n_states * n_actions, n_actions - 1, np.int32
    )
