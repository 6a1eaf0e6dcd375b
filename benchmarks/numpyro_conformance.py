"""Run NumPyro's own MCMC tests stock and with ChunkedMCMC in place of ``numpyro.infer.MCMC`` (issue 21).

    python benchmarks/numpyro_conformance.py PATH/TO/numpyro/test [--contract-only] [-k EXPR] [--timeout 1500]

``PATH/TO/numpyro/test`` is the ``test/`` folder of a NumPyro checkout (or of an export of
one: ``git archive COMMIT test``), whose parent holds NumPyro's ``pyproject.toml`` (its
pytest settings: warnings as errors). Nothing is downloaded. The files run are
:data:`TEST_FILES`; each runs in two pytest processes, one stock and one with
``numpyro.infer.MCMC`` and ``numpyro.infer.mcmc.MCMC`` replaced by
:class:`~bicrl.samplers.chunked.ChunkedMCMC` before the test modules import them (this
module is also that process's pytest plugin). It prints the counts of both runs and the
tests that pass stock but not with ChunkedMCMC.

``test/test_pickle.py`` imports ``numpyro.contrib.funsor``, which needs ``funsor``: pass
``--extra-path`` a folder holding it (``pip install --target DIR funsor``) if the
environment lacks it, or that file fails to collect in both runs.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

TEST_FILES = (
    "infer/test_mcmc.py",
    "infer/test_hmc_gibbs.py",
    "infer/test_ensemble_mcmc.py",
    "test_pickle.py",
)
"""NumPyro's test files that issue 21's filer ran, relative to NumPyro's ``test/``."""

LONG_STATISTICAL_TESTS = (
    "unnormalized_normal_x64 correlated_mvn logistic_regression_x64 uniform_normal improper_normal beta_bernoulli_x64"
    " dirichlet_categorical_x64 test_dense_mass change_point_x64 binomial_stable_x64 improper_prior"
    " prior_with_sample_shape chain_inside_jit structured_mass linear_model gaussian_model gibbs_gmm_1d"
    " discrete_gibbs_enum discrete_gibbs_bernoulli hmcecs_normal_normal estimate_likelihood functional"
).split()
"""Names (``-k`` substrings) of the tests that check a kernel's moments on thousands of draws, and
``test_chain_inside_jit`` (a ~90 s compilation): ``--contract-only`` leaves them out (see benchmarks/README.md)."""

SUBSTITUTE_VARIABLE = "BICRL_CONFORMANCE_SUBSTITUTE"
REPORT_VARIABLE = "BICRL_CONFORMANCE_REPORT"
REPO_ROOT = Path(__file__).resolve().parent.parent

# ---------------------------------------------------------------------------- the plugin


def substitute_chunked_mcmc() -> None:
    """Make ``numpyro.infer.MCMC`` (both names of it) be ChunkedMCMC, before the tests import it."""
    import numpyro.infer
    import numpyro.infer.mcmc

    from bicrl.samplers.chunked import ChunkedMCMC

    numpyro.infer.MCMC = numpyro.infer.mcmc.MCMC = ChunkedMCMC


if os.environ.get(SUBSTITUTE_VARIABLE) == "1":
    substitute_chunked_mcmc()


def _outcome(report) -> str | None:
    """One test phase's outcome, or None for a phase that settles nothing (a passed setup or teardown)."""
    if hasattr(report, "wasxfail"):
        return "xpassed" if report.passed else "xfailed"
    if report.failed:
        return "failed" if report.when == "call" else "error"
    if report.skipped:
        return "skipped"
    return "passed" if report.when == "call" else None


def _record(node: str, outcome: str | None) -> None:
    """Append a phase's outcome to the report as it comes, so that a run stopped by a timeout keeps it."""
    path = os.environ.get(REPORT_VARIABLE)
    if path and outcome is not None:
        with open(path, "a") as report:
            report.write(json.dumps([node, outcome]) + "\n")


def pytest_runtest_logreport(report):
    _record(report.nodeid, _outcome(report))


def pytest_collectreport(report):
    if report.failed:
        _record(report.nodeid, "error")


def read_outcomes(path: Path) -> dict:
    """``{node id: outcome}`` from a report: a failed phase (a teardown after a passed call too) fails the test."""
    outcomes: dict[str, str] = {}
    lines = path.read_text().splitlines() if path.exists() else []
    for node, outcome in map(json.loads, lines):
        if outcomes.get(node) not in ("failed", "error"):
            outcomes[node] = outcome
    return outcomes


# ---------------------------------------------------------------------------- the driver


def run_tests(test_dir: Path, files, substitute: bool, keyword, timeout: float, extra_path, report: Path) -> None:
    """One pytest process over ``files``, its outcomes written to ``report`` (:func:`read_outcomes`).

    pytest's output goes to ``report`` with the suffix ``.log``. A run stopped by ``timeout``
    writes no report (its session does not finish): run fewer tests (``-k``) then.
    """
    paths = [str(REPO_ROOT / "benchmarks"), str(REPO_ROOT), *extra_path, os.environ.get("PYTHONPATH", "")]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in paths if p), **{REPORT_VARIABLE: str(report)})
    env[SUBSTITUTE_VARIABLE] = "1" if substitute else "0"
    command = [sys.executable, "-m", "pytest", "-q", "-n", "0", "-p", "no:cacheprovider", "-p", "numpyro_conformance"]
    command += ["-k", keyword] if keyword else []
    command += [str(test_dir / name) for name in files]
    print("+", "SUBSTITUTE=1" if substitute else "SUBSTITUTE=0", " ".join(command[1:]), flush=True)
    log = report.with_suffix(".pytest.log")
    with log.open("w") as stream:
        try:
            subprocess.run(
                command, cwd=test_dir.parent, env=env, timeout=timeout, stdout=stream, stderr=subprocess.STDOUT
            )
        except subprocess.TimeoutExpired:
            print(f"timed out after {timeout:.0f} s; counting the tests that finished")
    lines = log.read_text().strip().splitlines()
    print(f"{lines[-1] if lines else '(no output)'}  (pytest's output: {log})")


def counts(outcomes: dict) -> dict:
    """``{outcome: number of tests}``."""
    tally: dict[str, int] = {}
    for outcome in outcomes.values():
        tally[outcome] = tally.get(outcome, 0) + 1
    return dict(sorted(tally.items()))


def only_chunked_failures(stock: dict, chunked: dict) -> list[str]:
    """The tests that pass stock and do not pass with ChunkedMCMC."""
    return sorted(node for node, outcome in stock.items() if outcome == "passed" and chunked.get(node) != "passed")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("test_dir", type=Path, help="the test/ folder of a NumPyro checkout or export")
    parser.add_argument("--files", nargs="+", default=list(TEST_FILES), help="test files, relative to test_dir")
    parser.add_argument("-k", dest="keyword", default=None, help="pytest -k selection, for both runs")
    parser.add_argument(
        "--contract-only", action="store_true", help="leave out LONG_STATISTICAL_TESTS (what -k adds is kept)"
    )
    parser.add_argument("--timeout", type=float, default=1500.0, help="seconds per pytest process")
    parser.add_argument("--extra-path", nargs="*", default=[], help="folders put on PYTHONPATH (e.g. funsor's)")
    parser.add_argument(
        "--only", choices=("stock", "chunked", "neither"), help="run one of the two (the other read from --out)"
    )
    parser.add_argument("--out", type=Path, default=None, help="folder for the outcome JSONs (default: a temp folder)")
    args = parser.parse_args(argv)
    if args.contract_only:
        keep = f"not ({' or '.join(LONG_STATISTICAL_TESTS)})"
        args.keyword = keep if args.keyword is None else f"({args.keyword}) and {keep}"
    test_dir = args.test_dir.resolve()
    if not (test_dir / args.files[0]).exists():
        parser.error(f"test_dir: {test_dir / args.files[0]} does not exist")
    out = args.out or Path(tempfile.mkdtemp(prefix="numpyro-conformance-"))
    out.mkdir(parents=True, exist_ok=True)
    results = {}
    for name, substitute in (("stock", False), ("chunked", True)):
        report = out / f"{name}.json"
        if args.only in (None, name):
            report.unlink(missing_ok=True)
            run_tests(test_dir, args.files, substitute, args.keyword, args.timeout, args.extra_path, report)
        results[name] = read_outcomes(report)
        print(f"{name}: {counts(results[name])}", flush=True)
    failures = only_chunked_failures(results["stock"], results["chunked"])
    print(f"\npass stock, not with ChunkedMCMC: {len(failures)}")
    for node in failures:
        print(f"  {node}  [{results['chunked'].get(node, 'not run')}]")
    print(f"outcomes: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
