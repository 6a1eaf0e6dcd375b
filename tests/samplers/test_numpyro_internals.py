"""NumPyro's private ``MCMC`` attributes that ChunkedMCMC needs: present, meaning what we assume, used in one file."""

import ast
import importlib.metadata
import pathlib
import re
import tomllib

import jax
import numpy as np
import numpyro
import numpyro.distributions as dist
from numpyro.infer import MCMC, NUTS

from bicrl.samplers import numpyro_internals
from bicrl.samplers.numpyro_internals import PRIVATE_ATTRIBUTES

ROOT = pathlib.Path(__file__).resolve().parents[2]


def _model():
    numpyro.sample("x", dist.Normal(0.0, 1.0))


def test_the_installed_numpyro_is_in_the_pinned_range_and_the_checked_release():
    requirement = next(
        entry
        for entry in tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
        if entry.startswith("numpyro")
    )
    lower, upper = re.fullmatch(r"numpyro>=([\d.]+),<([\d.]+)", requirement).groups()
    installed = importlib.metadata.version("numpyro")
    as_tuple = lambda text: tuple(int(part) for part in text.split("."))  # noqa: E731
    assert as_tuple(lower) <= as_tuple(installed) < as_tuple(upper)
    assert as_tuple(numpyro_internals.CHECKED_NUMPYRO_VERSION)[:2] == as_tuple(installed)[:2]


def test_numpyro_mcmc_has_every_private_attribute_and_its_readers_use_them():
    mcmc = MCMC(NUTS(_model), num_warmup=5, num_samples=7, num_chains=2, chain_method="sequential", progress_bar=False)
    lower, upper = numpyro_internals.kept_step_range(mcmc)
    assert (lower, upper) == (5, 12)
    mcmc.run(jax.random.key(0))
    missing = [name for name in PRIVATE_ATTRIBUTES if not hasattr(mcmc, name)]
    assert not missing, (
        f"numpyro {numpyro.__version__} has no MCMC.{missing}: re-check bicrl/samplers/numpyro_internals.py"
    )
    assert numpyro_internals.collected_field_names(mcmc) == ("z", ("z", "diverging"))
    assert numpyro_internals.stored_last_state(mcmc) is mcmc.last_state
    # What store_draws writes is what the public readers return.
    draws = {"z": {"x": np.arange(6.0).reshape(2, 3)}}
    flat = {"z": {"x": np.arange(6.0)}}
    numpyro_internals.store_draws(mcmc, "state", draws, flat)
    assert mcmc.last_state == "state"
    np.testing.assert_array_equal(mcmc.get_samples(group_by_chain=True)["x"], draws["z"]["x"])
    np.testing.assert_array_equal(mcmc.get_samples()["x"], flat["z"]["x"])
    numpyro_internals.record_run_arguments(mcmc, ("a",), {"b": 1})
    assert (mcmc._args, mcmc._kwargs) == (("a",), {"b": 1})
    mcmc.warmup(jax.random.key(1))
    assert numpyro_internals.warmup_state(mcmc) is not None
    numpyro_internals.refresh_kept_step_range(mcmc)
    # The bounds ignore warmup(): a run after it keeps (0, num_samples), as ChunkedMCMC.run sets itself.
    assert numpyro_internals.kept_step_range(mcmc) == (5, 12)


def test_no_other_module_touches_them():
    private = set(PRIVATE_ATTRIBUTES)
    offenders = []
    for path in sorted((ROOT / "bicrl").rglob("*.py")):
        if path.name == "numpyro_internals.py":
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Attribute) and node.attr in private:
                offenders.append(f"{path.relative_to(ROOT)}:{node.lineno} .{node.attr}")
    assert not offenders, offenders


def test_a_numpyro_kernel_awaits_init_when_new_or_unpickled():
    import pickle

    kernel = NUTS(_model)
    assert numpyro_internals.kernel_awaits_init(kernel)
    kernel.init(jax.random.key(0), 2, None, (), {})
    assert not numpyro_internals.kernel_awaits_init(kernel)
    assert numpyro_internals.kernel_awaits_init(pickle.loads(pickle.dumps(kernel)))
    # A kernel without the attribute is never initialised again.
    assert not numpyro_internals.kernel_awaits_init(object())
