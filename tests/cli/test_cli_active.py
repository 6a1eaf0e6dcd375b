"""``bicrl active``, run in-process through :func:`bicrl.cli.main`."""

from __future__ import annotations

import csv
import io
import json
import re
import subprocess
import sys
import threading

import numpy as np
import pytest

from bicrl import cli
from bicrl.cli.active import OUTPUT_FILES
from bicrl.io import read_demonstrations, read_environment, read_posterior, read_queries
from tests.cli.helpers import ENV_SPEC, assert_one_line_error, run

STEPS = "150"
QUERIES = 2
PER_QUERY = 3


def read_csv(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("active")
    env = folder / "env.json"
    env.write_text(json.dumps(ENV_SPEC))
    demos = folder / "demos.csv"
    status = cli.main(
        ["simulate", "--env", str(env), "--trajectories", "3", "--beta", "1", "--seed", "0", "--out", str(demos)]
    )
    assert status == 0
    return {"folder": folder, "env": env, "demos": demos}


def active_arguments(files, out, *extra):
    return [
        "active",
        "--env",
        files["env"],
        "--demos",
        files["demos"],
        "--queries",
        QUERIES,
        "--per-query",
        PER_QUERY,
        "--out",
        out,
        "--steps",
        STEPS,
        "--seed",
        "4",
        # Grid Walk (no warm-up, one compilation) keeps these runs short; the default (gibbs) has tests of its own.
        "--sampler",
        "gridwalk",
        *extra,
    ]


@pytest.fixture(scope="module")
def default_run(files):
    out = files["folder"] / "default"
    status = cli.main([str(arg) for arg in active_arguments(files, out)])
    return status, out


def test_active_writes_rounds_queries_demonstrations_and_posterior(files, default_run):
    status, out = default_run
    assert status == 0
    assert sorted(path.name for path in out.iterdir()) == sorted(OUTPUT_FILES)
    environment = read_environment(files["env"])
    initial = read_demonstrations(files["demos"], environment)

    rounds = read_csv(out / "rounds.csv")
    assert [int(row["round"]) for row in rounds] == list(range(QUERIES + 1))
    assert [int(row["n_pairs"]) for row in rounds] == [initial.n_pairs + PER_QUERY * q for q in range(QUERIES + 1)]
    # Each round's verdict over its chains is recorded; the default strategy scores the next query.
    for row in rounds:
        assert row["converged"] in ("0", "1") and float(row["max_rhat"]) >= 1.0
        assert float(row["min_ess_bulk"]) >= 0 and float(row["min_ess_tail"]) >= 0
    assert all(float(row["best_information"]) > 0 for row in rounds[:-1]) and rounds[-1]["best_information"] == "nan"
    assert (rounds[0]["queried_row"], rounds[0]["queried_col"]) == ("-1", "-1")
    for row in rounds:
        for name in ("map_tpr", "map_fpr", "map_fnr", "top_m_tpr", "top_m_fpr", "top_m_fnr"):
            assert 0.0 <= float(row[name]) <= 1.0
        assert float(row["variance_sum"]) >= 0 and float(row["wall_time_s"]) > 0

    queries = read_csv(out / "queries.csv")
    assert list(queries[0]) == ["round", "row", "col", "action"]
    assert [int(row["round"]) for row in queries] == [q for q in range(1, QUERIES + 1) for _ in range(PER_QUERY)]
    for row in queries:
        round_ = int(row["round"])
        assert (row["row"], row["col"]) == (rounds[round_]["queried_row"], rounds[round_]["queried_col"])
        assert (row["row"], row["col"]) != ("0", "0")  # never the goal

    record = read_queries(out / "queries.csv", environment)
    demonstrations = read_demonstrations(out / "demonstrations.csv", environment)
    assert demonstrations.n_pairs == initial.n_pairs + QUERIES * PER_QUERY
    np.testing.assert_array_equal(np.asarray(demonstrations.state[initial.n_pairs :]), record.state)
    np.testing.assert_array_equal(np.asarray(demonstrations.action[initial.n_pairs :]), record.action)

    tree = read_posterior(out / "posterior.nc")
    assert tree["posterior"]["constraints"].shape == (4, int(STEPS), 3, 3)  # 4 chains by default, as infer
    attrs = tree.attrs
    assert attrs["command"] == "bicrl active" and attrs["strategy"] == "information"  # the default
    assert (attrs["queries"], attrs["per_query"], attrs["seed"], attrs["steps"]) == (QUERIES, PER_QUERY, 4, int(STEPS))
    assert (attrs["chains"], attrs["queries_asked"], attrs["stop_reason"]) == (4, QUERIES, "budget")
    assert attrs["convergence"] == ("converged" if rounds[-1]["converged"] == "1" else "not converged")
    assert attrs["convergence_max_rhat"] == float(rounds[-1]["max_rhat"])
    assert "map_estimate" in tree.children


def test_same_seed_replays_the_run_and_replay_file_reproduces_it(files, default_run, capsys, tmp_path):
    _, out = default_run
    again = tmp_path / "again"
    status, _, err = run(capsys, *active_arguments(files, again))
    assert status == 0, err
    replayed = tmp_path / "replayed"
    status, stdout, err = run(capsys, *active_arguments(files, replayed, "--replay", out / "queries.csv"))
    assert status == 0, err
    assert "round" in stdout and "TPR" in stdout and "conv (R-hat)" in stdout
    assert f"Stopped after {QUERIES} of at most {QUERIES} queries: asked all --queries" in stdout
    assert "Last round: Convergence: worst split R-hat" in stdout
    for folder in (again, replayed):
        assert (folder / "queries.csv").read_text() == (out / "queries.csv").read_text()
        assert (folder / "demonstrations.csv").read_text() == (out / "demonstrations.csv").read_text()
        first, second = read_csv(out / "rounds.csv"), read_csv(folder / "rounds.csv")
        for row_a, row_b in zip(first, second, strict=True):
            row_a.pop("wall_time_s"), row_b.pop("wall_time_s")
            assert row_a == row_b
        np.testing.assert_array_equal(
            read_posterior(out / "posterior.nc")["posterior"]["penalty"].values,
            read_posterior(folder / "posterior.nc")["posterior"]["penalty"].values,
        )


@pytest.mark.parametrize("strategy", ["variance", "random"])
def test_other_strategies_run(files, capsys, tmp_path, strategy):
    status, stdout, err = run(capsys, *active_arguments(files, tmp_path / strategy, "--strategy", strategy))
    assert status == 0, err
    assert f"Active learning ({strategy})" in stdout
    assert read_posterior(tmp_path / strategy / "posterior.nc").attrs["strategy"] == strategy


@pytest.fixture
def no_sampling(monkeypatch):
    """Fail the test if the command gets as far as active learning (validation must come first)."""
    import bicrl.active

    def refuse(*args, **kwargs):
        raise AssertionError("active learning started although the input was bad")

    monkeypatch.setattr(bicrl.active, "active_learning", refuse)


BAD_OPTIONS = [
    (["--queries", "-1"], "--queries: "),
    (["--per-query", "0"], "--per-query: "),
    (["--strategy", "entropy"], "--strategy: "),
    (["--steps", "0"], "--steps: "),
    (["--penalty-prior", "Normal(0, 1)"], "--penalty-prior: "),
    (["--constraint-prior", "Gamma(1, 1)"], "--constraint-prior: "),
    (["--expert-beta", "nan"], "--expert-beta: "),
    (["--seed", "-1"], "--seed: "),
    (["--chains", "0"], "--chains: "),
    (["--min-information", "-1"], "--min-information: "),
    (["--min-information", "inf"], "--min-information: "),
    (["--until-confident", "0.5"], "--until-confident: must lie in (0, 0.5)"),
    (["--until-confident", "x"], "--until-confident: must be a number"),
    (["--ask-timeout", "0"], "--ask-timeout: "),
    (["--ask"], "--ask: needs --expert-file"),
    (["--expert-file", "answers.csv", "--replay", "queries.csv"], "--expert-file: answer from --expert-file or"),
    (["--sampler", "nuts"], "--sampler: invalid choice: 'nuts'"),
    (["--warmup", "5"], "--warmup: gridwalk runs without warm-up, got 5"),
    (["--warm-start-warmup", "3"], "--warm-start-warmup: applies to samplers other than gridwalk"),
    (["--warm-start-warmup", "-1", "--sampler", "gibbs"], "--warm-start-warmup: "),
    (
        ["--flip-ratio", "3", "--sampler", "gibbs"],
        "--flip-ratio: applies to --sampler gridwalk or informed or tempered or multiflip only, not gibbs",
    ),
]


@pytest.mark.parametrize(("extra", "fragment"), BAD_OPTIONS)
def test_bad_options_are_one_line_errors(files, capsys, tmp_path, no_sampling, extra, fragment):
    arguments = active_arguments(files, tmp_path / "out")
    option, *value = extra
    if option in arguments:
        arguments[arguments.index(option) + 1] = value[0]
    else:
        arguments += extra
    status, _, err = run(capsys, *arguments)
    assert_one_line_error(status, err, fragment)
    assert not (tmp_path / "out").exists()


def test_a_run_that_cannot_fit_in_memory_is_refused_before_any_work(files, capsys, tmp_path, no_sampling, monkeypatch):
    import bicrl.io.bounded_reads

    monkeypatch.setattr(bicrl.io.bounded_reads, "memory_limit", lambda: 2**30)
    arguments = active_arguments(files, tmp_path / "out", "--chains", "1000000")
    status, _, err = run(capsys, *arguments)
    assert_one_line_error(status, err, "--steps: 150 draws x 1000000 chain(s) x 9 states need about")


def test_an_environment_without_truth_needs_replay_or_an_expert_file(files, capsys, tmp_path, no_sampling):
    spec = {key: value for key, value in ENV_SPEC.items() if key != "true_constraints"}
    env = tmp_path / "env.json"
    env.write_text(json.dumps(spec))
    arguments = active_arguments(files, tmp_path / "out")
    arguments[arguments.index("--env") + 1] = env
    status, _, err = run(capsys, *arguments)
    assert_one_line_error(status, err, "true_constraints: needed to simulate the expert")


def test_bad_files_are_one_line_errors_and_never_clobber(files, capsys, tmp_path, no_sampling):
    out = tmp_path / "out"
    out.mkdir()
    for name in OUTPUT_FILES:
        (out / name).write_text("earlier result")
    bad_demos = tmp_path / "bad.csv"
    bad_demos.write_text("row,col,action\n5,0,1\n")
    arguments = active_arguments(files, out)
    arguments[arguments.index("--demos") + 1] = bad_demos
    status, _, err = run(capsys, *arguments)
    assert_one_line_error(status, err, "bad.csv: line 2")
    assert all((out / name).read_text() == "earlier result" for name in OUTPUT_FILES)

    bad_replay = tmp_path / "queries.csv"
    bad_replay.write_text("round,state,action\n1,2,0\n")
    status, _, err = run(capsys, *active_arguments(files, out, "--replay", bad_replay))
    assert_one_line_error(status, err, "queries.csv: line 1: the header must be round,row,col,action")

    a_file = tmp_path / "file"
    a_file.write_text("")
    status, _, err = run(capsys, *active_arguments(files, a_file))
    assert_one_line_error(status, err, "--out: ")
    (tmp_path / "blocked").mkdir()
    (tmp_path / "blocked" / "rounds.csv").mkdir()
    status, _, err = run(capsys, *active_arguments(files, tmp_path / "blocked"))
    assert_one_line_error(status, err, "is a directory, not a file")


def test_a_replay_that_does_not_fit_is_an_error(files, capsys, tmp_path):
    # The goal is terminal, so no strategy ever asks about it: the replay must refuse round 1.
    record = tmp_path / "queries.csv"
    record.write_text("round,row,col,action\n" + "1,0,0,1\n" * PER_QUERY)
    out = tmp_path / "out"
    status, _, err = run(capsys, *active_arguments(files, out, "--replay", record))
    assert_one_line_error(status, err, "replay: round 1 asked 3 pairs at state")
    assert not (out / "rounds.csv").exists()


def test_a_bad_expert_file_is_a_one_line_error_before_any_work(files, capsys, tmp_path, no_sampling):
    answers = tmp_path / "answers.csv"
    answers.write_text("row,col,action\n1,1,7\n")
    before = answers.read_bytes()
    status, _, err = run(capsys, *active_arguments(files, tmp_path / "out", "--expert-file", answers))
    assert_one_line_error(status, err, "answers.csv: line 2: action 7 out of range")
    assert answers.read_bytes() == before
    missing = tmp_path / "missing.csv"
    status, _, err = run(capsys, *active_arguments(files, tmp_path / "out", "--expert-file", missing))
    assert_one_line_error(status, err, "missing.csv: cannot read")
    status, _, err = run(
        capsys, *active_arguments(files, tmp_path / "out", "--ask", "--expert-file", tmp_path / "no" / "a.csv")
    )
    assert_one_line_error(status, err, "--expert-file: folder")


# A long compile-bound case: in the slow run, which CI runs too (benchmarks/README.md, "Wall time of the test suite").
@pytest.mark.slow
def test_min_information_stops_before_a_query_not_worth_asking(files, capsys, tmp_path):
    # M_D answers among 4 actions carry at most M_D log 4 nats (4.2 here): no query is worth 100.
    out = tmp_path / "out"
    status, stdout, err = run(
        capsys, *active_arguments(files, out, "--strategy", "random", "--min-information", "100", "--chains", "2")
    )
    assert status == 0, err
    assert "Stopped after 0 of at most 2 queries: the best query's information fell below --min-information" in stdout
    rounds = read_csv(out / "rounds.csv")
    assert len(rounds) == 1 and 0 < float(rounds[0]["best_information"]) < 100
    assert read_csv(out / "queries.csv") == []
    attrs = read_posterior(out / "posterior.nc").attrs
    assert (attrs["queries_asked"], attrs["stop_reason"], attrs["min_information"]) == (0, "min_information", 100.0)
    assert (out / "demonstrations.csv").read_text().count("\n") == (files["demos"]).read_text().count("\n")


class _Requests(io.TextIOBase):
    """A stdout that keeps what is printed and counts ``--ask``'s requests as they come."""

    def __init__(self):
        self.text = io.StringIO()
        self.changed = threading.Condition()

    def write(self, text):
        with self.changed:
            self.text.write(text)
            self.changed.notify_all()
        return len(text)

    def wait_for_request(self, number, timeout=120.0):
        """The (row, col) of request ``number``, once it has been printed."""
        pattern = re.compile(rf"Query {number}: demonstrate \d+ more action\(s\) at row (\d+), col (\d+)")
        with self.changed:
            self.changed.wait_for(lambda: pattern.search(self.text.getvalue()), timeout)
            match = pattern.search(self.text.getvalue())
        return None if match is None else (int(match[1]), int(match[2]))


def test_ask_prints_each_state_waits_for_the_file_to_grow_and_resumes(files, tmp_path, monkeypatch):
    """A person (a thread) appends the answers each request asks for; the run goes on with them."""
    answers = tmp_path / "answers.csv"  # does not exist yet: the person creates it
    stdout = _Requests()
    monkeypatch.setattr(sys, "stdout", stdout)
    written = []

    def person():
        for number in range(1, QUERIES + 1):
            cell = stdout.wait_for_request(number)
            if cell is None:
                return
            lines = [f"{cell[0]},{cell[1]},{(number + k) % 4}" for k in range(PER_QUERY)]
            written.append((cell, [int(line.rsplit(",", 1)[1]) for line in lines]))
            with open(answers, "a") as handle:
                handle.write(("row,col,action\n" if number == 1 else "") + "\n".join(lines) + "\n")

    thread = threading.Thread(target=person, daemon=True)
    thread.start()
    out = tmp_path / "out"
    status = cli.main(
        [str(arg) for arg in active_arguments(files, out, "--chains", "2", "--ask", "--expert-file", answers)]
    )
    thread.join(timeout=5)
    assert status == 0, stdout.text.getvalue()
    assert len(written) == QUERIES
    assert "waiting up to 600 s" in stdout.text.getvalue()
    queries = read_csv(out / "queries.csv")
    for number, (cell, actions) in enumerate(written, start=1):
        rows = [row for row in queries if int(row["round"]) == number]
        assert [(int(row["row"]), int(row["col"])) for row in rows] == [cell] * PER_QUERY
        assert [int(row["action"]) for row in rows] == actions
    assert read_posterior(out / "posterior.nc").attrs["expert"] == f"answers in {answers} (asked with --ask)"


# A long compile-bound case: in the slow run, which CI runs too (benchmarks/README.md, "Wall time of the test suite").
@pytest.mark.slow
def test_ask_gives_up_after_the_timeout_and_writes_nothing(files, capsys, tmp_path):
    out = tmp_path / "out"
    answers = tmp_path / "answers.csv"
    arguments = active_arguments(files, out, "--chains", "1", "--ask", "--expert-file", answers, "--ask-timeout", "0.2")
    status, stdout, err = run(capsys, *arguments)
    assert_one_line_error(status, err, "answers.csv: no 3 answers at row")
    assert "after 0.2 s (--ask-timeout)" in err and "Query 1: demonstrate 3 more action(s)" in stdout
    assert not out.exists() or not any(out.iterdir())
    assert not answers.exists()


@pytest.mark.slow  # over a minute on two CPU cores with a cold compilation cache (two gibbs programs)
def test_the_default_sampler_is_gibbs_with_its_conditionals_in_the_posterior(files, capsys, tmp_path):
    out = tmp_path / "gibbs"
    arguments = active_arguments(files, out, "--warmup", "20", "--warm-start-warmup", "2", "--chains", "2")
    at = arguments.index("--sampler")
    del arguments[at : at + 2]  # the default
    status, stdout, err = run(capsys, *arguments)
    assert status == 0, err
    assert "2 gibbs chain(s) x 150 draws per round (20 warm-up in round 0, 2 after)" in stdout
    tree = read_posterior(out / "posterior.nc")
    assert tree.attrs["sampler"] == "gibbs"
    assert (tree.attrs["warmup"], tree.attrs["warm_start_warmup"]) == (20, 2)
    assert tree.attrs["init"] == "prior"  # the kernel's own default, recorded
    assert tree["sample_stats"]["conditional_probability"].shape == (2, int(STEPS), 3, 3)
    rounds = read_csv(out / "rounds.csv")
    assert tree.attrs["convergence_max_rhat"] == float(rounds[-1]["max_rhat"])


def test_a_bad_sampler_is_refused_before_jax_is_imported():
    code = (
        "import contextlib, io, sys\n"
        "from bicrl import cli\n"
        "with contextlib.redirect_stderr(io.StringIO()):\n"
        "    status = cli.main(['active', '--env', 'e.json', '--demos', 'd.csv', '--queries', '1', '--per-query', '1',"
        " '--out', 'o', '--sampler', 'nuts'])\n"
        "print('jax' in sys.modules, status)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.split() == ["False", "2"]
