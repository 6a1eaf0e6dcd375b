"""ENV.json ``"type": "gymnasium"``: one of Gymnasium's tabular environments, by id and keyword arguments.

``{"type": "gymnasium", "id": "CliffWalking-v1", "kwargs": {"is_slippery": false}, "gamma": 0.95}``
builds ``gymnasium.make(id, **kwargs)`` and reads its transition table
(:func:`bicrl.envs.gymnasium.tabular_mdp`). ``id`` must be one of Gymnasium's toy-text
environments with a table ``unwrapped.P`` (FrozenLake, CliffWalking, Taxi); ``kwargs`` hold
JSON scalars only; ``gamma`` (default 0.95) is the model's discount; ``rewards`` (a list of
one number per state) replaces the state rewards read from the table, for environments
whose rewards depend on more than the state entered (Taxi). CliffWalking ids give the
nominal MDP with the cliff unknown (cliff cells ordinary) and the cliff as the true
constraints (:mod:`bicrl.envs.cliff_walking`); other ids carry no truth.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from bicrl.io.values import SpecError, is_finite, is_number, spec_gamma

if TYPE_CHECKING:
    from bicrl.model.environment import Environment

__all__ = ["GYMNASIUM_KEYS", "build_gymnasium"]

GYMNASIUM_KEYS = {"required": ("id",), "optional": ("kwargs", "gamma", "rewards")}
"""The keys of a ``"gymnasium"`` ENV.json object besides ``"type"``."""


def _is_cliff_walking(env) -> bool:
    from gymnasium.envs.toy_text.cliffwalking import CliffWalkingEnv

    return isinstance(env.unwrapped, CliffWalkingEnv)


def build_gymnasium(spec: dict, source: str, folder: Path) -> Environment:
    """Build the environment of a ``"gymnasium"`` ENV.json object (keys checked by the caller).

    Raises
    ------
    SpecError
        Naming the key: ``type`` when Gymnasium is not installed, ``id``, ``kwargs``,
        ``gamma`` or ``rewards`` when invalid, ``id`` when the environment's table is.
    """
    from bicrl.envs.gymnasium import MISSING_GYMNASIUM, environment_of_env, make_tabular_env

    gamma = spec_gamma(spec) if "gamma" in spec else 0.95
    rewards = spec.get("rewards")
    if rewards is not None and (not isinstance(rewards, list) or not all(is_number(x) for x in rewards)):
        raise SpecError("rewards", f"must be a list of numbers (one per state), got {rewards!r:.80}")
    if rewards is not None and not all(is_finite(x) for x in rewards):
        raise SpecError("rewards", "must be finite (no NaN or inf)")
    try:
        env = make_tabular_env(spec["id"], spec.get("kwargs"))
    except ModuleNotFoundError as error:
        raise SpecError("type", f"'gymnasium' {MISSING_GYMNASIUM}") from error
    # make_tabular_env's messages start with the key ("id: ...", "kwargs: ..."), as SpecError's do.
    try:
        if _is_cliff_walking(env):
            if rewards is not None:
                raise SpecError("rewards", "not allowed for CliffWalking (its nominal rewards are the table's, -1)")
            from bicrl.envs.cliff_walking import cliff_walking_environment

            return cliff_walking_environment(env, gamma=gamma)
        if rewards is not None and len(rewards) != len(env.unwrapped.P):
            raise SpecError("rewards", f"must have {len(env.unwrapped.P)} entries (one per state), got {len(rewards)}")
        return environment_of_env(env, gamma=gamma, rewards=rewards)
    except SpecError:
        raise
    except ValueError as error:
        message = str(error)
        for key in ("rewards", "gamma"):  # mdp_from_successors names its argument first ("rewards too large ...")
            if message.startswith(key):
                raise SpecError(key, message.removeprefix(key).lstrip(" :")) from error
        raise SpecError("id", f"{spec['id']}: {message}") from error
    finally:
        env.close()
