"""Shared fixtures.

Tests that compare with exact enumeration run in float64 through the ``float64``
fixture (``jax.enable_x64(True)`` scoped to the test, the context-manager form of
``jax.config.update("jax_enable_x64", True)``), so the rest of the suite keeps
exercising the float32 default.
"""

from pathlib import Path

import jax
import numpy as np

# numpyro must be imported before arviz (see ../shared/notes/api-notes.md).
import numpyro  # noqa: F401
import pytest

from bicrl.compilation_cache import enable_compilation_cache

# Programs compiled by one test are reused by the next (and by the next run) from pytest's own cache folder.
enable_compilation_cache(Path(__file__).resolve().parent.parent / ".pytest_cache" / "jax-compilation")


@pytest.fixture
def float64():
    with jax.enable_x64(True):
        yield


@pytest.fixture(scope="module")
def float32():
    """JAX's default precision for a whole module, whatever another test module did to the global flag.

    A module asks for it with ``pytestmark = pytest.mark.usefixtures("float32")``.
    """
    with jax.enable_x64(False):
        yield


@pytest.fixture
def rng_key():
    return jax.random.key(20261214)


@pytest.fixture
def small_grid():
    """3 x 3, goal top-left, start bottom-right, the centre constrained (a strong signal)."""
    from bicrl.model import gridworld

    return gridworld(
        3, 3, goal=[(0, 0)], start=[(2, 2)], slip=0.1, gamma=0.9, true_constraints=[(1, 1)], true_penalty=-8.0
    )


def true_constraint_vector(environment):
    return np.asarray(environment.true_constraints, dtype=np.int32)


@pytest.fixture(scope="module")
def grid_environment():
    """3 x 3, goal top-left, start bottom-right, slip 0.1, no true constraints (for reading files against)."""
    from bicrl.model import gridworld

    return gridworld(3, 3, goal=[(0, 0)], start=[(2, 2)], slip=0.1)
