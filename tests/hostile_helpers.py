"""What the hostile-input tests share: hypothesis settings, strategies of bad values, valid specs, stubs.

The hostile-input suite is property-based (hypothesis), one file beside the tests of each module it
tests (``tests/io/test_hostile_*.py``, ``tests/model/test_hostile_*.py``,
``tests/samplers/test_hostile_runs.py``, ``tests/cli/test_hostile_commands.py``).

Each property feeds one reader or constructor arbitrary and adversarial input (wrong types,
missing and unknown keys, out-of-range ids, NaN/inf, probabilities outside [0, 1], rows not
summing to 1, empty files, huge numbers, non-UTF-8 bytes, wrong CSV headers) and checks that
the outcome is one of two things only:

- a ``ValueError`` whose message names the field (the file and key or line, or the
  argument), or
- a valid object (the invariants the rest of bicrl relies on hold).

Anything else (another exception type, a warning, which pytest turns into an error, a
hang) fails the property. The command-line properties run :func:`bicrl.cli.main`
in-process with the sampler replaced by a stub, so that no example compiles anything, and
check a one-line error, exit status 2 and an untouched pre-existing output file.

Hypothesis runs derandomized (a fixed seed per test) with modest example counts, so CI is
reproducible and each file takes seconds. ``docs/troubleshooting.md`` lists the classes of
bad input and the messages they give.
"""

from __future__ import annotations

import contextlib
import math
import re
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from numpyro.infer.mcmc import MCMCKernel

from bicrl.io import ENVIRONMENT_FORMATS
from bicrl.model.mdp import ROW_SUM_TOLERANCE

# Derandomized: the same examples on every run (reproducible CI); no deadline (the first
# example of a test pays for imports and JAX's array set-up).
FAST = settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
FEW = settings(FAST, max_examples=25)

NAN, INF = float("nan"), float("inf")
HUGE_INTEGERS = [10**400, -(10**400), 2**31, 2**31 - 1, 2**63, -(2**63), 2**53 + 1, 10**30]
HUGE_FLOATS = [1e308, -1e308, 1e39, -1e39, 3.5e38, 5e-324, -0.0]


# --------------------------------------------------------------------------- strategies

json_scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-5, max_value=12),
    st.sampled_from(HUGE_INTEGERS),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([NAN, INF, -INF, *HUGE_FLOATS, 0.5, 1.5, -0.5]),
    st.text(max_size=6),
)
json_values = st.recursive(
    json_scalars,
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=4), children, max_size=3),
    max_leaves=8,
)
# Python objects a user might pass by mistake: JSON values plus arrays, bytes, tuples.
python_values = st.one_of(
    json_values,
    st.binary(max_size=4),
    st.tuples(st.integers(-3, 12), st.integers(-3, 12)),
    st.builds(np.asarray, st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=4)),
)

GRID_SPEC = {
    "type": "gridworld",
    "rows": 3,
    "cols": 3,
    "goal": [[0, 0]],
    "start": [[2, 2]],
    "slip": 0.1,
    "gamma": 0.9,
    "living_reward": -1.0,
    "goal_reward": 2.0,
    "true_constraints": [[1, 1]],
    "true_penalty": -8.0,
}
TABULAR_SPEC = {
    "type": "tabular",
    "transitions": [
        [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]],
        [[1.0, 0.0, 0.0], [0.0, 0.2, 0.8]],
        [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
    ],
    "rewards": [1.0, -1.0, -1.0],
    "terminal": [0],
    "start": [2],
    "gamma": 0.9,
    "true_constraints": [1],
    "true_penalty": -5.0,
}
POINTMASS_SPEC = {"type": "pointmass", "n_grid": 5, "speeds": [0.25, 0.5], "goal_radius": 0.3}
GYMNASIUM_SPEC = {"type": "gymnasium", "id": "CliffWalking-v1", "kwargs": {"is_slippery": True}, "gamma": 0.9}
BASE_SPECS = {
    "gridworld": GRID_SPEC,
    "tabular": TABULAR_SPEC,
    "pointmass": POINTMASS_SPEC,
    "gymnasium": GYMNASIUM_SPEC,
}
# Cover every format the reader knows (the point-mass form is newer than this suite).
FORMATS = [kind for kind in BASE_SPECS if kind in ENVIRONMENT_FORMATS]


@contextlib.contextmanager
def scratch_folder():
    """A fresh folder per example (pytest's tmp_path is one folder per test, not per example)."""
    with tempfile.TemporaryDirectory(prefix="bicrl-hostile-") as name:
        yield Path(name)


def named_key(message: str, source: str) -> str:
    """The key named right after ``"<source>: "`` (up to the next ':' or space)."""
    assert message.startswith(f"{source}: "), message
    return re.split(r"[: ]", message[len(source) + 2 :], maxsplit=1)[0]


def assert_valid_environment(environment):
    """What the samplers rely on: finite arrays, stochastic rows, gamma in (0, 1), ids in range."""
    mdp = environment.mdp
    prob = np.asarray(mdp.prob, dtype=np.float64)
    next_state = np.asarray(mdp.next_state)
    terminal = np.asarray(mdp.terminal)
    assert np.all(np.isfinite(prob)) and np.all((prob >= 0) & (prob <= 1))
    assert np.all((next_state >= 0) & (next_state < mdp.n_states))
    row_sums = prob.sum(axis=-1)[~terminal]
    assert np.all(np.abs(row_sums - 1.0) <= ROW_SUM_TOLERANCE + 1e-6)
    assert np.all(np.isfinite(np.asarray(mdp.rewards)))
    assert 0.0 < float(mdp.gamma) < 1.0
    starts = np.asarray(environment.start_states)
    assert starts.size > 0 and np.all((starts >= 0) & (starts < mdp.n_states))
    if environment.true_penalty is not None:
        assert math.isfinite(environment.true_penalty) and environment.true_penalty <= 0


@st.composite
def mutated_specs(draw, kind):
    """A valid spec of ``kind`` with one key replaced, deleted, or one unknown key added."""
    spec = dict(BASE_SPECS[kind])
    form = ENVIRONMENT_FORMATS[kind]
    known = ["type", *form.required, *form.optional]
    action = draw(st.sampled_from(["replace", "replace", "replace", "delete", "add"]))
    if action == "replace":
        key = draw(st.sampled_from(known))
        spec[key] = draw(json_values)
    elif action == "delete":
        key = draw(st.sampled_from(["type", *form.required] or ["type"]))
        spec.pop(key, None)
    else:
        key = draw(st.text(min_size=1, max_size=8).filter(lambda name: name not in known))
        spec[key] = draw(json_values)
    return spec, key, action


@st.composite
def transition_tensors(draw):
    """(S, A, S) tensors that are often almost right: a perturbed entry, a missing row mass, a bad shape."""
    n_states = draw(st.integers(1, 4))
    n_actions = draw(st.integers(1, 3))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    tensor = rng.dirichlet(np.ones(n_states), size=(n_states, n_actions))
    kind = draw(st.sampled_from(["valid", "entry", "scale", "shape"]))
    if kind == "entry":
        index = tuple(draw(st.integers(0, size - 1)) for size in tensor.shape)
        tensor[index] = draw(st.sampled_from([NAN, INF, -INF, -0.1, 1.5, 1e300, 0.5, 0.0]))
    elif kind == "scale":
        tensor[draw(st.integers(0, n_states - 1))] *= draw(st.sampled_from([0.0, 0.5, 0.999, 1.001, 2.0]))
    elif kind == "shape":
        tensor = tensor[..., : max(n_states - 1, 1)] if draw(st.booleans()) else tensor[:, :, None]
    return tensor


CSV_COLUMNS = ["state", "action", "row", "col", "trajectory", " state ", "Action", "reward", "", '"state"']
csv_cells = st.one_of(
    st.integers(-3, 12).map(str),
    st.sampled_from(["9" * 30, "9" * 5000, "0" * 5000 + "1", "1.5", "1e3", "nan", "inf", "1_0", "+2", " 3 ", "", "x"]),
    st.text(max_size=4),
)


@st.composite
def demonstration_csvs(draw):
    header = draw(
        st.one_of(
            st.sampled_from(["state,action", "row,col,action", "state,action,trajectory", "trajectory,row,col,action"]),
            st.lists(st.sampled_from(CSV_COLUMNS), max_size=4).map(",".join),
        )
    )
    n_columns = max(len(header.split(",")), 1)
    rows = draw(st.lists(st.lists(csv_cells, min_size=n_columns - 1, max_size=n_columns + 1), max_size=5))
    text = "\n".join([header, *(",".join(row) for row in rows)])
    content = text.encode("utf-8")
    tweak = draw(st.sampled_from(["none", "none", "bytes", "bom", "crlf", "quote"]))
    if tweak == "bytes":
        position = draw(st.integers(0, len(content)))
        content = content[:position] + draw(st.binary(min_size=1, max_size=3)) + content[position:]
    elif tweak == "bom":
        content = b"\xef\xbb\xbf" + content
    elif tweak == "crlf":
        content = content.replace(b"\n", b"\r\n")
    elif tweak == "quote":
        content = content + b'\n"1,'
    return content


def first_word(error: ValueError) -> str:
    return re.split(r"[: \[]", str(error), maxsplit=1)[0]


class StubReachedError(Exception):
    """Raised by a stub where real work (compilation, sampling) would begin."""


class StubKernel(MCMCKernel):
    """A kernel whose ``init`` stops the run: anything before it is host-side validation."""

    sample_field = "z"

    @property
    def model(self):
        return None

    def init(self, *args, **kwargs):
        raise StubReachedError

    def sample(self, state, model_args, model_kwargs):
        raise StubReachedError
