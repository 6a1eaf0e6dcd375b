"""No command destroys a file it should not: outputs that are inputs, special files, partial sets.

The command-line cases that are refused do not sample (the check runs before the command);
the all-or-nothing cases of ``demo`` and ``active`` sample as little as they allow and are
marked slow; ``compare``'s runs with a canned table.
"""

from __future__ import annotations

import errno
import json
import os
import stat
from pathlib import Path

import numpy as np
import pytest

from bicrl import cli
from bicrl.cli import demo
from bicrl.cli.options import DEFAULT_SAMPLER
from bicrl.io.atomic_writes import NamedPath, WriteError, atomic_write, atomic_write_all, check_outputs, text_writer
from bicrl.samplers.registry import KERNELS
from tests.cli.helpers import DEMOS_TEXT, assert_one_line_error, run, without_warnings, write_problem


@pytest.fixture
def files(tmp_path):
    return write_problem(tmp_path)


def snapshot(folder: Path) -> dict:
    """Every entry of ``folder`` (recursively) with its bytes, or its file type if it is not a regular file."""
    entries = {}
    for path in sorted(folder.rglob("*")):
        mode = path.lstat().st_mode
        if stat.S_ISREG(mode):
            entries[str(path.relative_to(folder))] = path.read_bytes()
        else:
            entries[str(path.relative_to(folder))] = stat.S_IFMT(mode)
    return entries


def infer(files, out, *extra):
    return ["infer", "--env", files["env"], "--demos", files["demos"], "--out", out, "--steps", "20", *extra]


def simulate(env, out):
    return ["simulate", "--env", env, "--trajectories", "2", "--beta", "1", "--seed", "0", "--out", out]


# --------------------------------------------------------------------------- 1, 2: an output never overwrites an input


@pytest.mark.parametrize(("which", "option"), [("demos", "--demos"), ("env", "--env")])
def test_infer_refuses_to_write_its_posterior_over_an_input(files, capsys, which, option):
    before = snapshot(files["folder"])
    status, _, err = run(capsys, *infer(files, files[which]))
    assert_one_line_error(status, err, f"--out: {files[which]} is the same file as the input {option}")
    assert snapshot(files["folder"]) == before


def test_simulate_refuses_to_replace_its_environment(files, capsys):
    before = snapshot(files["folder"])
    status, _, err = run(capsys, *simulate(files["env"], files["env"]))
    assert_one_line_error(status, err, "is the same file as the input --env")
    assert snapshot(files["folder"]) == before


@pytest.mark.parametrize("link", [os.symlink, os.link])
def test_an_input_is_recognised_through_symlinks_and_hard_links(files, capsys, link):
    out = files["folder"] / "posterior.nc"
    link(files["demos"], out)
    status, _, err = run(capsys, *infer(files, out))
    assert_one_line_error(status, err, "is the same file as the input --demos")
    assert files["demos"].read_text() == DEMOS_TEXT


def test_infer_refuses_a_checkpoint_path_that_is_an_input(files, capsys):
    # POSTERIOR.nc.checkpoint.npz is written beside --out (on Ctrl-C even without --checkpoint-every).
    demos = files["folder"] / "posterior.nc.checkpoint.npz"
    demos.write_text(DEMOS_TEXT)
    arguments = ["infer", "--env", files["env"], "--demos", demos, "--out", files["folder"] / "posterior.nc"]
    status, _, err = run(capsys, *arguments)
    assert_one_line_error(status, err, "(the checkpoint of")
    assert "is the same file as the input --demos" in err
    assert demos.read_text() == DEMOS_TEXT


def test_infer_refuses_an_output_among_the_position_files(tmp_path, capsys):
    env = tmp_path / "env.json"
    env.write_text(json.dumps({"type": "pointmass", "n_grid": 5}))
    folder = tmp_path / "positions"
    folder.mkdir()
    for name in ("a.csv", "b.csv"):
        (folder / name).write_text("x,y\n0.5,0.0\n0.5,0.5\n0.5,1.0\n")
    before = snapshot(tmp_path)
    arguments = ["infer", "--env", env, "--positions", str(folder / "*.csv"), "--out", folder / "b.csv"]
    status, _, err = run(capsys, *arguments)
    assert_one_line_error(status, err, "is the same file as the input --positions")
    assert snapshot(tmp_path) == before


def test_a_tabular_environments_transitions_file_is_an_input(tmp_path, capsys):
    transitions = np.zeros((2, 1, 2))
    transitions[:, 0, 1] = 1.0
    np.save(tmp_path / "P.npy", transitions)
    env = tmp_path / "env.json"
    spec = {
        "type": "tabular",
        "transitions": "P.npy",
        "rewards": [-1.0, 1.0],
        "terminal": [1],
        "start": [0],
        "gamma": 0.9,
        "true_constraints": [],
        "true_penalty": -5.0,
    }
    env.write_text(json.dumps(spec))
    before = snapshot(tmp_path)
    status, _, err = run(capsys, *simulate(env, tmp_path / "P.npy"))
    assert_one_line_error(status, err, f"is the same file as the input --env {tmp_path / 'P.npy'} (the transitions of")
    assert snapshot(tmp_path) == before


def test_the_check_leaves_a_piped_environment_for_the_command_to_read(fifo):
    from bicrl.io import environment_files

    # --env <(...) is a pipe that can be read once: the check must not open it (it would block here).
    assert environment_files(fifo) == [fifo]


def test_compare_checks_the_csv_it_writes_beside_the_table(files, capsys):
    # --out demos.md writes demos.csv beside it: the demonstrations.
    before = snapshot(files["folder"])
    status, _, err = run(
        capsys, "compare", "--env", files["env"], "--demos", files["demos"], "--out", files["folder"] / "demos.md"
    )
    assert_one_line_error(status, err, f"--out: {files['demos']} (the CSV written beside")
    assert "is the same file as the input --demos" in err
    assert snapshot(files["folder"]) == before


@pytest.mark.parametrize("which", ["demos", "replay"])
def test_active_refuses_an_output_folder_holding_its_inputs(files, capsys, which):
    out = files["folder"] / "run"
    out.mkdir()
    demos = out / "demonstrations.csv"
    demos.write_text(DEMOS_TEXT)
    replay = out / "queries.csv"
    replay.write_text("round,row,col,action\n1,1,2,0\n")
    arguments = ["active", "--env", files["env"], "--queries", "1", "--per-query", "1", "--out", out]
    arguments += ["--demos", demos if which == "demos" else files["demos"]]
    if which == "replay":
        arguments += ["--replay", replay]
    before = snapshot(files["folder"])
    status, _, err = run(capsys, *arguments)
    assert_one_line_error(status, err, f"is the same file as the input --{which}")
    assert snapshot(files["folder"]) == before


def test_every_command_declares_what_it_reads_and_writes():
    commands = next(action for action in cli.build_parser()._actions if action.dest == "command").choices
    assert set(cli.COMMANDS) == set(commands) and all(callable(module.files) for module in cli.COMMANDS.values())


def test_check_outputs_allows_distinct_and_absent_files(tmp_path):
    (tmp_path / "in.csv").write_text("x")
    (tmp_path / "old.nc").write_text("x")
    outputs = [NamedPath("--out", tmp_path / "old.nc"), NamedPath("--out", tmp_path / "new.nc")]
    check_outputs(outputs, [NamedPath("--demos", tmp_path / "in.csv"), NamedPath("--env", tmp_path / "absent")])


# --------------------------------------------------------------------------- 4: special files are refused


@pytest.fixture
def fifo(tmp_path):
    path = tmp_path / "pipe.csv"
    os.mkfifo(path)
    return path


@pytest.mark.parametrize("through_symlink", [False, True])
def test_atomic_write_refuses_to_replace_a_fifo(tmp_path, fifo, through_symlink):
    target = fifo
    if through_symlink:
        target = tmp_path / "link.csv"
        target.symlink_to(fifo)
    with pytest.raises(OSError, match="not a regular file") as raised:
        atomic_write(target, text_writer("x"))
    assert raised.value.filename == str(target)
    assert stat.S_ISFIFO(fifo.lstat().st_mode)
    assert sorted(os.listdir(tmp_path)) == sorted({fifo.name, target.name})


def test_check_outputs_refuses_a_device():
    with pytest.raises(ValueError, match=r"^--out: /dev/null exists and is not a regular file"):
        check_outputs([NamedPath("--out", Path("/dev/null"))])


def test_simulate_refuses_a_fifo_before_any_work(files, fifo, capsys):
    status, _, err = run(capsys, *simulate(files["env"], fifo))
    assert_one_line_error(status, err, f"--out: {fifo} exists and is not a regular file")
    assert stat.S_ISFIFO(fifo.lstat().st_mode)


def test_demo_refuses_a_fifo_among_its_outputs(tmp_path, capsys):
    out = tmp_path / "demo"
    out.mkdir()
    os.mkfifo(out / "figure1.png")
    status, _, err = run(capsys, "demo", "--out", out)
    assert_one_line_error(status, err, f"--out: {out / 'figure1.png'} exists and is not a regular file")
    assert os.listdir(out) == ["figure1.png"]


# --------------------------------------------------------------------------- 3: several files, all or nothing


@pytest.fixture
def old_outputs(tmp_path):
    """a.txt and c.txt exist with old contents; b.txt does not exist."""
    (tmp_path / "a.txt").write_text("old a")
    (tmp_path / "c.txt").write_text("old c")
    return tmp_path


def test_atomic_write_all_replaces_every_file_and_leaves_no_temporary(old_outputs):
    os.chmod(old_outputs / "a.txt", 0o640)
    names = ("a.txt", "b.txt", "c.txt")
    atomic_write_all([(old_outputs / name, text_writer(f"new {name}")) for name in names])
    assert {name: (old_outputs / name).read_text() for name in names} == {name: f"new {name}" for name in names}
    assert sorted(os.listdir(old_outputs)) == list(names)
    assert (old_outputs / "a.txt").stat().st_mode & 0o777 == 0o640


@pytest.mark.parametrize("error", [RuntimeError("figure failed"), KeyboardInterrupt()])
def test_a_failing_writer_leaves_every_old_output_untouched(old_outputs, error):
    before = snapshot(old_outputs)

    def fail(temporary):
        temporary.write_text("half")
        raise error

    files = [(old_outputs / "a.txt", text_writer("new")), (old_outputs / "b.txt", text_writer("new"))]
    with pytest.raises((WriteError, KeyboardInterrupt)):
        atomic_write_all([*files, (old_outputs / "c.txt", fail)])
    assert snapshot(old_outputs) == before


def test_a_failing_rename_puts_back_the_files_already_renamed(old_outputs, monkeypatch):
    before = snapshot(old_outputs)
    replace = os.replace

    def replace_failing_on_c(source, destination):
        if Path(destination).name == "c.txt" and ".tmp" in Path(source).name:
            raise OSError(errno.EIO, "Input/output error", str(source))
        return replace(source, destination)

    monkeypatch.setattr(os, "replace", replace_failing_on_c)
    names = ("a.txt", "b.txt", "c.txt")
    with pytest.raises(OSError) as raised:
        atomic_write_all([(old_outputs / name, text_writer("new")) for name in names])
    assert raised.value.filename == str(old_outputs / "c.txt")
    assert snapshot(old_outputs) == before  # a.txt old again, b.txt gone again, no backup or temporary left


def test_a_failing_backup_leaves_no_backup_behind(old_outputs, monkeypatch):
    from bicrl.io import atomic_writes

    before = snapshot(old_outputs)
    backup = atomic_writes._backup

    def backup_failing_on_c(path):
        if path.name == "c.txt":
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return backup(path)

    monkeypatch.setattr(atomic_writes, "_backup", backup_failing_on_c)
    with pytest.raises(OSError):
        atomic_write_all([(old_outputs / name, text_writer("new")) for name in ("a.txt", "b.txt", "c.txt")])
    assert snapshot(old_outputs) == before


def test_atomic_write_all_refuses_one_file_named_twice(old_outputs):
    with pytest.raises(ValueError, match="same output twice"):
        atomic_write_all([(old_outputs / "a.txt", text_writer("1")), (old_outputs / "." / "a.txt", text_writer("2"))])
    assert (old_outputs / "a.txt").read_text() == "old a"


def failing_write_text(fragment: str):
    """A ``Path.write_text`` that fails with a full disk when the file name contains ``fragment``."""
    write_text = Path.write_text

    def write(self, *args, **kwargs):
        if fragment in self.name:
            raise OSError(errno.ENOSPC, "No space left on device", str(self))
        return write_text(self, *args, **kwargs)

    return write


def test_compare_writes_its_table_and_csv_all_or_nothing(files, capsys, monkeypatch):
    from bicrl import compare
    from bicrl.cli import compare as compare_command

    # The table's content does not matter here, only how it is written: one canned row, no sampling.
    row = compare.KernelComparison("gridwalk", "", 2, 0, 10, *[0.5] * (len(compare.COLUMNS) - 5))
    monkeypatch.setattr(compare, "compare_kernels", lambda *args, **kwargs: [row])
    monkeypatch.setattr(compare_command, "_exact_in_float64", lambda *args: None)
    table = files["folder"] / "table.md"
    table.write_text("old table")
    (files["folder"] / "table.csv").write_text("old csv")
    before = snapshot(files["folder"])
    monkeypatch.setattr(Path, "write_text", failing_write_text(".csv"))
    status, _, err = run(capsys, "compare", "--env", files["env"], "--demos", files["demos"], "--out", table)
    assert_one_line_error(status, err, f"{files['folder'] / 'table.csv'}: No space left on device")
    assert snapshot(files["folder"]) == before


@pytest.mark.slow  # about 30 s: the demo's 8 x 10 problem compiles and plots
def test_demo_writes_its_three_files_all_or_nothing(tmp_path, capsys, monkeypatch):
    from matplotlib.figure import Figure

    def broken(self, *args, **kwargs):
        raise RuntimeError("no PNG today")

    # Few draws are enough to test the writes (the verdict on them warns, which is not what is tested here).
    spec = KERNELS[DEFAULT_SAMPLER]
    monkeypatch.setitem(KERNELS, DEFAULT_SAMPLER, spec._replace(default_samples=20, default_warmup=5))
    monkeypatch.setattr(demo, "DEMO_PAPER_MAX_STEPS", 20)
    monkeypatch.setattr(Figure, "savefig", broken)
    out = tmp_path / "demo"
    out.mkdir()
    for name in ("posterior.nc", "summary.csv", "figure1.png"):
        (out / name).write_text(f"old {name}")
    before = snapshot(tmp_path)
    status, _, err = run(capsys, "demo", "--out", out)
    assert_one_line_error(
        status, without_warnings(err), f"{out / 'figure1.png'}: cannot write it: RuntimeError: no PNG today"
    )
    assert snapshot(tmp_path) == before


@pytest.mark.slow  # about 20 s: one round of Grid Walk compiles
def test_active_writes_its_four_files_all_or_nothing(files, capsys, monkeypatch):
    out = files["folder"] / "run"
    out.mkdir()
    for name in ("rounds.csv", "queries.csv", "demonstrations.csv", "posterior.nc"):
        (out / name).write_text(f"old {name}")
    before = snapshot(files["folder"])
    # demonstrations.csv is neither the first file staged nor the first one c7ef2eb wrote.
    monkeypatch.setattr(Path, "write_text", failing_write_text(".demonstrations."))
    arguments = ["active", "--env", files["env"], "--demos", files["demos"], "--queries", "0", "--per-query", "1"]
    status, _, err = run(capsys, *arguments, "--out", out, "--steps", "20")
    # 20 steps of the default kernel warn that they have not converged; the write error is what is tested.
    assert_one_line_error(status, without_warnings(err), f"{out / 'demonstrations.csv'}: No space left on device")
    assert snapshot(files["folder"]) == before


# --------------------------------------------------------------------------- 10: write errors name the output


def test_a_full_disk_names_the_output_not_the_temporary(tmp_path):
    path = tmp_path / "out.csv"

    def full(temporary):
        raise OSError(errno.ENOSPC, "No space left on device", str(temporary))

    with pytest.raises(OSError) as raised:
        atomic_write(path, full)
    assert (raised.value.errno, raised.value.filename) == (errno.ENOSPC, str(path))
    assert os.listdir(tmp_path) == []


def test_simulate_reports_a_full_disk_in_one_line_naming_its_output(files, capsys, monkeypatch):
    out = files["folder"] / "new.csv"
    monkeypatch.setattr(Path, "write_text", failing_write_text("new"))
    status, _, err = run(capsys, *simulate(files["env"], out))
    assert_one_line_error(status, err, f"bicrl: error: {out}: No space left on device")
    assert ".tmp" not in err
    assert sorted(os.listdir(files["folder"])) == ["demos.csv", "env.json"]


def test_a_netcdf_library_error_names_the_posterior(tmp_path, monkeypatch):
    import xarray

    from bicrl.io import write_posterior
    from tests.io.test_io import small_tree

    def broken(self, *args, **kwargs):
        raise RuntimeError("NetCDF: HDF error")

    tree = small_tree()
    monkeypatch.setattr(xarray.DataTree, "to_netcdf", broken)
    with pytest.raises(WriteError, match=r"posterior.nc: cannot write it: RuntimeError: NetCDF: HDF error$") as raised:
        write_posterior(tmp_path / "posterior.nc", tree)
    assert isinstance(raised.value.__cause__, RuntimeError)
    assert os.listdir(tmp_path) == []
