"""Validation of a checkpoint's values against the run about to resume from it.

:func:`bicrl.checkpoint.read_checkpoint` checks a file's structure; this module checks
that what it holds can be the state of *this* run, before anything is compiled: a
tampered but well-formed checkpoint (draws removed or cut, the position changed, a
negative step count, a total of 10**12 steps beyond ``--steps``, constraint bits of 7,
a penalty outside its prior's support, float draws where integers belong) would
otherwise resume into a posterior with the wrong draws. Every error names the file and
the field.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np

__all__ = ["ExpectedRun", "SiteSupport", "validate_checkpoint"]


class SiteSupport(NamedTuple):
    """What the values of one sampled site may be.

    Attributes
    ----------
    integer : bool
        Whether the site holds integers (constraint bits) or floats.
    event_shape : tuple of int
        The shape of one draw of the site, ``(S,)`` for the constraints, ``()`` for the penalty.
    contains : callable
        ``contains(values) -> bool array`` of the same shape: in the site's support.
    description : str
        The support in words, for messages (``"0 or 1"``, ``"the support of Uniform(-30, 0)"``).
    """

    integer: bool
    event_shape: tuple
    contains: Callable[[np.ndarray], np.ndarray]
    description: str


class ExpectedRun(NamedTuple):
    """What a checkpoint of a run must agree with.

    Attributes
    ----------
    total_steps : int
        Warm-up plus kept steps of the run.
    first_kept_step : int
        The warm-up.
    num_chains : int
    sites : dict of str to SiteSupport
        The sampled sites, all of which the draws and the state's position hold.
    sample_field : str
        The state's field holding the sites (NumPyro's ``sample_field``, ``"z"``).
    state_sites : dict of str to SiteSupport, optional
        The sites checked in the state's position, default ``sites``: HMC kernels keep
        continuous sites unconstrained there, so only their discrete sites can be checked.
    """

    total_steps: int
    first_kept_step: int
    num_chains: int
    sites: dict
    sample_field: str = "z"
    state_sites: dict | None = None


def _check_values(path: Path, field: str, values: np.ndarray, support: SiteSupport, leading: tuple) -> None:
    shape = leading + tuple(support.event_shape)
    if values.shape != shape:
        raise ValueError(f"{path}: {field}: shape {values.shape}, expected {shape}")
    is_integer = np.issubdtype(values.dtype, np.integer) or values.dtype == np.bool_
    if support.integer != is_integer:
        kind = "integers" if support.integer else "floats"
        raise ValueError(f"{path}: {field}: dtype {values.dtype}, expected {kind}")
    inside = np.asarray(support.contains(values), dtype=bool)
    if not support.integer:
        inside &= np.isfinite(values)
    if not np.all(inside):
        bad = values[~inside].flat[0].item()
        raise ValueError(f"{path}: {field}: holds {bad!r}, outside {support.description}")


def _state_sites(state_paths: list, sample_field: str) -> dict:
    """Site name -> index of its leaf, from paths such as ``.z['penalty']``."""
    prefix = f".{sample_field}['"
    sites = {}
    for index, place in enumerate(state_paths):
        if place.startswith(prefix) and place.endswith("']"):
            sites[place[len(prefix) : -2]] = index
    return sites


def validate_checkpoint(path, progress, state_paths: list, expected: ExpectedRun) -> None:
    """Refuse a checkpoint whose position, draws or state cannot be those of the run ``expected``.

    Checked: the total and first kept step equal the run's, ``0 <= steps done <= total``;
    every draws array has shape ``(chains, kept, ...)`` with ``kept = max(0, steps done -
    first kept)``; the draws and the state's position hold exactly the expected sites,
    each with its dtype kind, shape and values in its support (bits 0 or 1, a penalty
    inside its prior's support, no NaN).

    Parameters
    ----------
    path : str or Path
        The checkpoint, for messages.
    progress : ChunkProgress
        As read by :func:`bicrl.checkpoint.read_checkpoint` (``state`` a list of leaves).
    state_paths : list of str
        Each state leaf's place (``.z['constraints']``).
    expected : ExpectedRun

    Raises
    ------
    ValueError
        ``"<path>: <field>: <what is wrong>"``.
    """
    path = Path(path)
    if progress.total_steps != expected.total_steps:
        raise ValueError(
            f"{path}: position: total steps {progress.total_steps}, but this run does {expected.total_steps} "
            "(warm-up + steps)"
        )
    if progress.first_kept_step != expected.first_kept_step:
        raise ValueError(
            f"{path}: position: first kept step {progress.first_kept_step}, but this run's warm-up is "
            f"{expected.first_kept_step}"
        )
    if not 0 <= progress.steps_done <= progress.total_steps:
        raise ValueError(f"{path}: position: steps done {progress.steps_done} outside [0, {progress.total_steps}]")
    kept = max(0, progress.steps_done - progress.first_kept_step)
    leading = (expected.num_chains, kept)

    draws = progress.draws
    if kept > 0 or draws:
        sample = draws.get(expected.sample_field)
        if not isinstance(sample, dict) or set(sample) != set(expected.sites):
            found = sorted(sample) if isinstance(sample, dict) else []
            raise ValueError(
                f"{path}: draws/{expected.sample_field}: holds sites {found}, expected {sorted(expected.sites)}"
            )
        for name, support in expected.sites.items():
            _check_values(path, f"draws/{expected.sample_field}/{name}", sample[name], support, leading)
        for name, values in draws.items():
            if name != expected.sample_field and (isinstance(values, dict) or values.shape[:2] != leading):
                shape = "a group" if isinstance(values, dict) else f"shape {values.shape}"
                raise ValueError(f"{path}: draws/{name}: {shape}, expected (chains, kept draws) = {leading}")

    state_sites = _state_sites(state_paths, expected.sample_field)
    chain_axis = (expected.num_chains,) if expected.num_chains > 1 else ()
    checked = expected.sites if expected.state_sites is None else expected.state_sites
    for name, support in checked.items():
        if name not in state_sites:
            raise ValueError(f"{path}: state: the sampler state holds no {expected.sample_field}[{name!r}]")
        index = state_sites[name]
        _check_values(path, f"state/{index} ({state_paths[index]})", progress.state[index], support, chain_axis)
