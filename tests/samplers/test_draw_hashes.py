"""Every registered kernel's draws, extra fields and final state, pinned bit for bit.

The hashes were recorded on the kernels before their Metropolis steps were refactored onto
one shared core (commit c7ef2eb plus this test); a refactor that changes any operation's
order or dtype changes them. Each case is a short run of the paper's workload (8 x 10
grid, 40 Boltzmann demonstrations, float32) long enough to make every kind of move:
bit flips and penalty moves (prior jumps for ``multiflip``), replica swaps for
``tempered``, NUTS / HMC trajectories with a short warm-up for the HMC kernels, and the
conjugate Gibbs step of a hierarchical ``Beta(1, 1)`` constraint prior for ``gridwalk``
and ``informed``.

The final state is hashed leaf by leaf in ``jax.tree.flatten`` order, the order a
checkpoint stores (:mod:`bicrl.checkpoint`): the same hash means a checkpoint written
before the refactor resumes the very same chain after it.

The hashes pin this JAX/XLA version on this CPU. When either changes, record them again
(``python tests/samplers/test_draw_hashes.py`` prints them) at a commit whose kernels are
known to be unchanged, never to make a refactor pass.
"""

from __future__ import annotations

import hashlib
import sys

import jax
import numpy as np
import numpyro.distributions as dist
import pytest

from bicrl.model import make_problem, paper_constraint_prior, paper_gridworld, simulate_boltzmann_demonstrations
from bicrl.samplers.registry import run_sampler
from bicrl.samplers.run_settings import make_run_settings

# case -> kernel, kept draws, warm-up, constraint prior (None: the default Bernoulli).
# Every run has 2 chains, so that the kernels' batched chain paths are the ones pinned.
CASES = {
    "gridwalk": ("gridwalk", 300, 0, None),
    "gridwalk-beta": ("gridwalk", 150, 0, "beta"),
    "dhmcgibbs": ("dhmcgibbs", 3, 3, None),
    "mixedhmc": ("mixedhmc", 3, 3, None),
    "informed": ("informed", 25, 0, None),
    "informed-beta": ("informed", 15, 0, "beta"),
    "tempered": ("tempered", 60, 0, None),
    "multiflip": ("multiflip", 25, 0, None),
}

# Kernels whose recorded path is their chains batched in one program (chain_method="vectorized").
_BATCHED = {"gridwalk", "informed", "tempered", "multiflip"}

# Recorded on the unmodified kernels (commit c7ef2eb).
EXPECTED = {
    "gridwalk": {
        "sample/constraints": "d0804caa49ca1c3fb00f947285bec09f7951b86c67c67e04b59ee8b67b0aeb2b",
        "sample/penalty": "e4144fc6472a020a0fd87baf13c7707dc229c502a89425cc1b223c77261ab799",
        "extra/accept_prob": "320ca211da192a32bea48c53ba28d3714dbcebdbd20757652b2c675a90d55299",
        "extra/potential_energy": "b438a6c6d50a24a97b3c1d7801a13cfe08bb26e358ce81f5bf4d61a6166e9da1",
        "last_state": "aecb27aefe2f559d6ba2f14cedda4864947d41d3398f0cb4749f97386768bea3",
    },
    "gridwalk-beta": {
        "sample/constraint_probability": "1e402685745bc6a10d32cc1b4caf3eda3ece13e146389f2cae810277eaa7a8e1",
        "sample/constraints": "26f314a7fbae766901c9e7bdd3aa4676ea4461ccac3f0cd39f930c55f56b5720",
        "sample/penalty": "d52573f23e6ec01fef093682f6d9ae1d7375e3466435387725bae26b91179e3c",
        "extra/accept_prob": "c6db62a734824e2c1c3a63ec544d206cab22d91862bc7ef39ffaf4a7c445876d",
        "extra/potential_energy": "615cee9d03d76fe5465a816af0c193c565e34c07e0a7467cb8f22ff055140759",
        "last_state": "b9b91f7188164b1d2e2c7eef7c1c8b0a7e1e563aa3ffea90b6c7591b7982ed2b",
    },
    "dhmcgibbs": {
        "sample/constraints": "24311e3c307596fefa590a2c5459dc1ecc40fd86911f9dccc0bd8ced306b7ebf",
        "sample/penalty": "f4ed9c314cd3453392b6446363d2a8097128610d16b7852f74a116f79c0a294f",
        "extra/accept_prob": "79f82a8226fee125d69a294be1f3d19dbc3947ffb9551ca951cfcdbd31105f3e",
        "extra/num_steps": "0a028d4e933acbfcfbb0b82967bda2028f6a893590a9ff2d0a1b393fda0d6c39",
        "extra/potential_energy": "10e3efc9ac93f70e70e70211d1c6086a11dbc137a6c73ad762431d50cfa3b59e",
        "last_state": "7d955e82a74b5a82a50f40f6a44ba040d2c0937e081da3d04e3b24f6aa711381",
    },
    "mixedhmc": {
        "sample/constraints": "b8182825771fc621f83be13c2f78c662712117d281f660631dbded5bbaf85d30",
        "sample/penalty": "a5d3d5a9b138ef2a3009d4a5b89571928bce69d4175ffab85388c02caa6f5c0c",
        "extra/accept_prob": "c492fc0ca37f616b24a60bad43179709e3a10f5ff2f9d3e288af5cf9773e554a",
        "extra/num_steps": "0b467558d3902ac1b9f9f02423d935b99c91ccad809a4b177b7897c40ae05c7b",
        "extra/potential_energy": "46eb65489c0f0b4256e9786ad912fcea9ddaea851794d08faa198359ca396626",
        "last_state": "97de7e4f624d376657095cca3344c1d1ee54ec627c173e0d0ecd647cf3807931",
    },
    "informed": {
        "sample/constraints": "a9094ec1a6edb90b21bbda07aeb907f8e18ab29cdda363583d448314f4765df4",
        "sample/penalty": "3b2a80de6d57e3583f450963c652288c88992878e094b75d991149d9e0c9a31f",
        "extra/accept_prob": "4c34dd480f80fc1965b761c56bf76572e3dfa2629e3e5aba81b42e32d7c56ef9",
        "extra/potential_energy": "fc7130938df24e9bce4798cd667ec9aa54102b6bd0a60a57f713389b292755d1",
        "last_state": "13def6d5699b06b24adc8714733817ef6944805ebc91e1f6bd73e367d2f01353",
    },
    "informed-beta": {
        "sample/constraint_probability": "ba3cc16f75074783831446e1ac3cc44d1b9293032f9f4753d4b2f96f87b5446a",
        "sample/constraints": "c9a7ab60b652db621d2994fe16f02e49ad64fbb1e94d684ba9c110ff2756a297",
        "sample/penalty": "a1c99c2588fe0f3b374600185cf87aab0062ab1ec4e6e086b2992ee1c0e03f74",
        "extra/accept_prob": "20fb5cabe77ddac3f905fcd9d350d43d377564e0eaa63285338d85ed9992ec12",
        "extra/potential_energy": "bde8161afd1b1ce8903da64bade1abffd0d3145835bf3a44594b20870f0f10a7",
        "last_state": "2373e315532e18c0e735d118dc24d7e5029048493e4a14fe7db86b3acaf3567c",
    },
    "tempered": {
        "sample/constraints": "44c496a9e5405d426a019b3c70250a4eb0846f463b34ebcf99dc5b983973b179",
        "sample/penalty": "b0bfe3a0ace7db1f10332d2187274c5e9eedf9fb754bce983e5f80d872c7e322",
        "extra/accept_prob": "21dba8963722bdcd75981af242b3ca0445852cb98b5640b5866e3497fab09ac9",
        "extra/potential_energy": "270aa67debe307c90cb16c09a13173fcb7bd37e23a2755840a5421626a1c787a",
        # The state gained the t = 1 replica's move counters (2026-12-24); its other leaves, in their order, still
        # hash to the value recorded at c7ef2eb, 128069a50543bee3dc9f871134849ee882d98a09f29af1278f4ff239adfaee20.
        "last_state": "dd2f0d99c0455c3720ecb6affc067de0ae9c188a96e02a1be41787de047a68ac",
    },
    "multiflip": {
        "sample/constraints": "3e2408f47e8ed3723c1a3b157a5cc8ee4682e3e24546b8dde7f87f9c09be3200",
        "sample/penalty": "a37bb4207fbf70df289711a4cf3c435a8b8a34428faa9f85136a2369c02d210b",
        "extra/accept_prob": "30c6551cf2ca6b1af2ba0cefd5a46da626c22590293f0b2c2ff8f996aff249cc",
        "extra/potential_energy": "bf93eaeb6da41d506fd8a6b7616ebeedb24bec00e4eec96faff0c711669262dd",
        "last_state": "3ce00161992555c0d909fe9d6de7b1149a3f1b80df608f85690f848fd8241b6a",
    },
}


def _paper_problem():
    environment = paper_gridworld()
    demonstrations = simulate_boltzmann_demonstrations(
        jax.random.key(0),
        environment.mdp,
        environment.true_constraints.astype(int),
        environment.true_penalty,
        beta=1.0,
        n_trajectories=40,
        start_states=environment.start_states,
    )
    return environment.mdp, demonstrations


@pytest.fixture(scope="module")
def paper_problem():
    return _paper_problem()


def _digest(leaf) -> str:
    if jax.dtypes.issubdtype(getattr(leaf, "dtype", None), jax.dtypes.prng_key):
        leaf = jax.random.key_data(leaf)
    array = np.ascontiguousarray(np.asarray(leaf))
    digest = hashlib.sha256(f"{array.dtype.str}{array.shape}".encode())
    digest.update(array.tobytes())
    return digest.hexdigest()


def _hashes(case: str, problem) -> dict:
    name, num_samples, num_warmup, constraint_prior = CASES[case]
    mcmc = run_sampler(
        name,
        make_problem(
            *problem, constraint_prior=dist.Beta(1.0, 1.0) if constraint_prior == "beta" else paper_constraint_prior()
        ),
        make_run_settings(num_samples=num_samples, num_warmup=num_warmup, num_chains=2, seed=3),
        # The recorded path: the chains batched in one program (on CPU the registry now
        # dispatches them one by one, whose draws are the same; tests/samplers/test_chunked.py).
        chain_method_override="vectorized" if name in _BATCHED else None,
    )
    hashes = {f"sample/{site}": _digest(value) for site, value in mcmc.get_samples(group_by_chain=True).items()}
    hashes |= {f"extra/{field}": _digest(value) for field, value in mcmc.get_extra_fields(group_by_chain=True).items()}
    state = hashlib.sha256()
    for leaf in jax.tree.leaves(mcmc.last_state):
        state.update(_digest(leaf).encode())
    hashes["last_state"] = state.hexdigest()
    return hashes


# Compiling NUTS / HMC through value iteration's implicit derivative takes about a minute
# per kernel here, so the two HMC cases run with the slow tests (only their MAP tracker is
# shared with the Metropolis kernels). Every case compiles its own program (20-40 s on 2
# cores), so the default suite keeps the paper's sampler and one chain-batched kernel; CI's
# slow run checks the rest.
_SLOW = {"dhmcgibbs", "mixedhmc", "gridwalk-beta", "informed-beta", "tempered", "multiflip"}


@pytest.mark.parametrize(
    "case", [pytest.param(case, marks=pytest.mark.slow) if case in _SLOW else case for case in CASES]
)
def test_draws_are_bitwise_unchanged(case, paper_problem):
    assert _hashes(case, paper_problem) == EXPECTED[case]


if __name__ == "__main__":
    problem = _paper_problem()
    for case in sys.argv[1:] or CASES:
        print(f"    {case!r}: {_hashes(case, problem)!r},", flush=True)
