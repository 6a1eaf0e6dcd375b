"""RunSettings: validated once by make_run_settings; the seed bound lives in one place."""

import subprocess
import sys

import numpy as np
import pytest

from bicrl.samplers.registry import KERNELS, kernel_run_settings
from bicrl.samplers.run_settings import MAX_SEED, RunSettings, make_run_settings, validate_seed


def test_defaults_are_left_to_the_kernel():
    settings = make_run_settings()
    assert settings == RunSettings(num_samples=None, num_warmup=None, num_chains=1, seed=0)
    for name, spec in KERNELS.items():
        resolved = kernel_run_settings(name, settings)
        assert (resolved.num_samples, resolved.num_warmup) == (spec.default_samples, spec.default_warmup), name
    given = make_run_settings(num_samples=7, num_warmup=0, num_chains=2, seed=5)
    assert kernel_run_settings("gibbs", given) == given


def test_numpy_integers_are_taken_as_ints():
    settings = make_run_settings(
        num_samples=np.int64(3), num_warmup=np.int32(0), num_chains=np.uint8(2), seed=np.int64(9)
    )
    assert settings == (3, 0, 2, 9) and all(type(value) is int for value in settings)


BAD_SETTINGS = [
    ({"num_samples": 0}, "num_samples must be an integer >= 1, got 0"),
    ({"num_samples": 2.0}, "num_samples must be an integer >= 1, got 2.0"),
    ({"num_samples": True}, "num_samples must be an integer >= 1, got True"),
    ({"num_warmup": -1}, "num_warmup must be an integer >= 0, got -1"),
    ({"num_chains": 0}, "num_chains must be an integer >= 1, got 0"),
    ({"num_chains": None}, "num_chains must be an integer >= 1, got None"),
    ({"seed": -1}, "seed must be an integer >= 0, got -1"),
    ({"seed": "3"}, "seed must be an integer >= 0, got '3'"),
    ({"seed": 2**32}, r"seed must be an integer in \[0, 4294967295\], got 4294967296"),
    ({"seed": 2**63}, r"seed must be an integer in \[0, 4294967295\]"),
]


@pytest.mark.parametrize(("change", "message"), BAD_SETTINGS)
def test_bad_settings_are_value_errors_naming_the_argument(change, message):
    with pytest.raises(ValueError, match=f"^{message}"):
        make_run_settings(**change)


def test_the_seed_bound_is_jax_random_keys():
    # jax.random.key keeps 32 bits of a seed: the largest seed is the largest uint32.
    assert MAX_SEED == np.iinfo(np.uint32).max
    assert validate_seed(MAX_SEED) == MAX_SEED and make_run_settings(seed=MAX_SEED).seed == MAX_SEED
    with pytest.raises(ValueError, match=r"^seeds\[2\] must be an integer in"):
        validate_seed(MAX_SEED + 1, "seeds[2]")


def test_the_command_line_reads_the_bound_here_without_jax():
    code = (
        "import sys, bicrl.cli.options as options, bicrl.samplers.run_settings as settings; "
        "print('jax' in sys.modules, options.seed(str(settings.MAX_SEED)) == settings.MAX_SEED)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.split() == ["False", "True"]
