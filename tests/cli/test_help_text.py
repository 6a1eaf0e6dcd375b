"""``--help`` names the kernels that take each option from the registry, and imports no JAX."""

import subprocess
import sys

from bicrl.cli.options import kernel_option_help, per_kernel
from bicrl.samplers.registry import KERNELS, setting_defaults


def test_infer_help_derives_the_kernel_lists_from_the_registry_without_importing_jax():
    code = (
        "import contextlib, io, sys\n"
        "from bicrl import cli\n"
        "text = io.StringIO()\n"
        "with contextlib.redirect_stdout(text):\n"
        "    status = cli.main(['infer', '--help'])\n"
        "print('jax' in sys.modules, status)\n"
        "print(' '.join(text.getvalue().split()))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    imported, help_text = result.stdout.splitlines()
    assert imported == "False 0"
    assert "bit flips per penalty move (gridwalk, tempered: default 20; informed, multiflip: default 4)" in help_text
    assert "sd of the penalty proposal (gridwalk, informed, tempered, multiflip: default 1)" in help_text
    assert "multiflip only: scale in (0, 1] of every bit's flip probability (default 0.5)" in help_text
    assert "dhmcgibbs only: the Metropolised (modified) Gibbs proposal (default: False)" in help_text
    assert "tempered only: likelihood temperatures 1 = t0 > t1 > ... >= 0 (default 1,0.3,0.1,0)" in help_text
    assert "discarded draws per chain (default 400 for gibbs; 200 for dhmcgibbs and mixedhmc; 0 otherwise)" in help_text
    assert "start of each chain (default: prior draws for gibbs; all bits off otherwise)" in help_text
    vectorized = ", ".join(name for name, spec in KERNELS.items() if spec.vectorized)
    assert f"batched by the kernel ({vectorized}) or under jax.vmap (dhmcgibbs, mixedhmc)" in help_text


def test_a_kernel_option_names_every_kernel_with_the_setting(monkeypatch):
    # A kernel registered later is named in the help with no help text edited.
    from bicrl.samplers import registry

    toy = KERNELS["gridwalk"]._replace(constructor="bicrl.samplers.informed:InformedFlip")
    monkeypatch.setitem(registry.KERNELS, "toy", toy)
    assert list(setting_defaults("flip_ratio")) == ["gridwalk", "informed", "tempered", "multiflip", "toy"]
    assert kernel_option_help("flip_ratio", "flips") == (
        "flips (gridwalk, tempered: default 20; informed, multiflip, toy: default 4)"
    )
    assert kernel_option_help("modified", "Metropolised", with_default=False) == "dhmcgibbs only: Metropolised"


def test_per_kernel_says_the_commonest_value_last_as_otherwise():
    assert per_kernel({"a": "1", "b": "0", "c": "0"}) == "1 for a; 0 otherwise"
    assert per_kernel({"a": "1", "b": "2", "c": "0", "d": "0", "e": "2"}) == "1 for a; 0 for c and d; 2 otherwise"
    assert per_kernel({"a": "3", "b": "3"}) == "3"
