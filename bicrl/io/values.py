"""Validated values of an ENV.json object: numbers, integers, cells and state ids, named by their key.

Each ``spec_*`` function reads one key of a decoded JSON object and returns its value, or
raises :class:`SpecError` naming the key; :func:`bicrl.io.environments.environment_from_spec`
adds the file name in front.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "MAX_INT32",
    "SpecError",
    "has_non_number",
    "is_finite",
    "is_int",
    "is_number",
    "spec_cells",
    "spec_gamma",
    "spec_integer",
    "spec_number",
    "spec_numbers",
    "spec_state_ids",
    "spec_true_penalty",
]

# jax.random.key truncates larger seeds and int32 ids cannot hold more.
MAX_INT32 = 2**31 - 1


class SpecError(ValueError):
    """A ValueError about one key of a spec, before the file name is known."""

    def __init__(self, key: str, detail: str):
        super().__init__(f"{key}: {detail}")


def is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def is_finite(value) -> bool:
    """``math.isfinite``, but False for an integer beyond float64 (where it raises OverflowError)."""
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def spec_number(spec: dict, key: str) -> float:
    value = spec[key]
    if not is_number(value):
        raise SpecError(key, f"must be a number, got {value!r:.80}")
    if not is_finite(value):
        raise SpecError(key, f"must be finite, got {value!r:.80}")
    return float(value)


def spec_integer(spec: dict, key: str, minimum: int) -> int:
    value = spec[key]
    if isinstance(value, bool) or not isinstance(value, int):
        raise SpecError(key, f"must be an integer, got {value!r:.80}")
    if not minimum <= value <= MAX_INT32:
        raise SpecError(key, f"must be an integer in [{minimum}, {MAX_INT32}], got {value}")
    return value


def spec_gamma(spec: dict, key: str = "gamma") -> float:
    gamma = spec_number(spec, key)
    if not 0.0 < gamma < 1.0:
        raise SpecError(key, f"must lie in (0, 1), got {gamma}")
    return gamma


def spec_true_penalty(spec: dict) -> float | None:
    if "true_penalty" not in spec:
        return None
    penalty = spec_number(spec, "true_penalty")
    if penalty > 0:
        raise SpecError("true_penalty", f"must be <= 0, got {penalty}")
    # Every format here defaults gamma to 0.95; a bad gamma is reported under its own key.
    gamma = spec.get("gamma", 0.95)
    if is_number(gamma) and is_finite(gamma) and 0 < gamma < 1:
        # The bound depends on JAX's float dtype (x64 or not): JAX is imported here, not before.
        from bicrl.model.mdp import validate_value_scale

        try:
            validate_value_scale([penalty], gamma, name="true_penalty")
        except ValueError as error:
            raise SpecError("true_penalty", str(error).removeprefix("true_penalty ")) from error
    return penalty


def spec_cells(spec: dict, key: str, rows: int, cols: int, non_empty: bool) -> list[list[int]]:
    value = spec[key]
    if not isinstance(value, list):
        raise SpecError(key, f"must be a list of [row, col] pairs, got {value!r:.80}")
    if non_empty and not value:
        raise SpecError(key, "must name at least one cell")
    for cell in value:
        if not (isinstance(cell, list) and len(cell) == 2 and all(is_int(x) for x in cell)):
            raise SpecError(key, f"must be a list of [row, col] integer pairs, got element {cell!r:.80}")
        row, col = cell
        if not (0 <= row < rows and 0 <= col < cols):
            raise SpecError(key, f"cell [{row}, {col}] is off the {rows} x {cols} grid")
    return [list(cell) for cell in value]


def is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def spec_state_ids(spec: dict, key: str, n_states: int, non_empty: bool) -> np.ndarray:
    value = spec[key]
    if not isinstance(value, list) or not all(is_int(x) for x in value):
        raise SpecError(key, f"must be a list of integer state ids, got {value!r:.80}")
    if non_empty and not value:
        raise SpecError(key, "must name at least one state")
    for state in value:
        if not 0 <= state < n_states:
            raise SpecError(key, f"state id {state} out of range [0, {n_states})")
    return np.asarray(value, dtype=np.int64)


def has_non_number(value, depth: int) -> bool:
    """Whether a nested list holds anything but numbers, or lists nested deeper than ``depth``."""
    if isinstance(value, list):
        return depth == 0 or any(has_non_number(item, depth - 1) for item in value)
    return not is_number(value)


def spec_numbers(spec: dict, key: str, length: int | None) -> tuple[float, ...]:
    value = spec[key]
    what = "an [x, y] pair of numbers" if length == 2 else "a non-empty list of numbers"
    if not isinstance(value, list) or not value or (length is not None and len(value) != length):
        raise SpecError(key, f"must be {what}, got {value!r:.80}")
    if not all(is_number(x) for x in value):
        raise SpecError(key, f"must be {what}, got {value!r:.80}")
    if not all(is_finite(x) for x in value):
        raise SpecError(key, f"must be finite (no NaN or inf), got {value!r:.80}")
    return tuple(float(x) for x in value)
