"""Faults a run meets in the wild: a second writer, a full or read-only disk, ``kill -9`` in a write, leftovers.

- Two runs of one ``--out``: the second is refused in one line (an advisory ``flock`` on
  ``.OUT.lock``, held by another process here).
- A full disk (``OSError(ENOSPC)``, and netCDF's ``RuntimeError: NetCDF: HDF error``) or a
  read-only folder while the posterior is written: one line naming the output, the old
  file untouched, no temporary left. A real full tmpfs where mounting is allowed.
- ``kill -9`` of a subprocess at each point of :func:`atomic_write_all`: the outputs are
  all old or all new, and the next run removes the temporaries left behind (only this
  output's own).
"""

from __future__ import annotations

import errno
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from bicrl.checkpoint import checkpoint_path
from bicrl.io.atomic_writes import atomic_write, remove_stale_temporaries
from bicrl.io.output_lock import lock_path, output_lock
from tests.cli.helpers import PAPER_RUN, assert_one_line_error, run, write_problem


@pytest.fixture
def files(tmp_path):
    return {**write_problem(tmp_path), "out": tmp_path / "t.nc"}


def infer_argv(files, *extra):
    return [
        "infer",
        *PAPER_RUN,
        "--env",
        files["env"],
        "--demos",
        files["demos"],
        "--out",
        files["out"],
        "--steps",
        20,
        "--warmup",
        0,
        *extra,
    ]


def hidden_entries(folder: Path) -> list[str]:
    return sorted(name for name in os.listdir(folder) if name.startswith("."))


# --------------------------------------------------------------------------- concurrent writers


def test_a_second_writer_of_the_same_output_is_refused(files, capsys):
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time\n"
            "from bicrl.io.output_lock import output_lock\n"
            f"with output_lock({str(files['out'])!r}):\n"
            "    print('locked', flush=True)\n"
            "    time.sleep(60)\n",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        status, _, err = run(capsys, *infer_argv(files))
        assert_one_line_error(
            status, err, f"--out: {files['out']} is being written by another bicrl process (pid {holder.pid})"
        )
        assert not files["out"].exists() and not checkpoint_path(files["out"]).exists()
    finally:
        holder.kill()
        holder.wait()
        holder.stdout.close()
    # The kernel dropped the killed holder's lock: the output can be locked again.
    with output_lock(files["out"]) as path:
        assert path == lock_path(files["out"])
    assert not lock_path(files["out"]).exists()  # removed on release


def test_the_lock_file_is_checked_like_every_output(files, capsys):
    lock_path(files["out"]).mkdir()
    status, _, err = run(capsys, *infer_argv(files))
    assert_one_line_error(status, err, f"(the lock file of {files['out']}) is a directory")


# --------------------------------------------------------------------------- full and read-only disks


@pytest.mark.parametrize(
    "error",
    [OSError(errno.ENOSPC, "No space left on device"), RuntimeError("NetCDF: HDF error")],
    ids=["ENOSPC", "netcdf-hdf-error"],
)
def test_a_full_disk_while_writing_the_posterior_is_one_line_naming_it(files, capsys, monkeypatch, error):
    files["out"].write_bytes(b"the previous posterior")

    def full_disk(self, path, *arguments, **keywords):
        Path(path).write_bytes(b"half a file")  # what a full disk leaves in the temporary
        if isinstance(error, OSError):
            raise OSError(error.errno, error.strerror, str(path))
        raise error

    monkeypatch.setattr(xr.DataTree, "to_netcdf", full_disk)
    status, _, err = run(capsys, *infer_argv(files))
    # The convergence warning (one short chain) comes first; then the one error line.
    errors = [line for line in err.splitlines() if line.startswith("bicrl: error: ")]
    assert status == 2 and "Traceback" not in err
    assert len(errors) == 1 and errors[0].startswith(f"bicrl: error: {files['out']}: "), err
    assert ".tmp" not in err  # the output is named, never the hidden temporary
    assert files["out"].read_bytes() == b"the previous posterior"
    assert hidden_entries(files["folder"]) == []


def test_a_read_only_folder_is_refused_in_one_line(files, capsys, monkeypatch):
    def read_only(*arguments, **keywords):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr("tempfile.mkstemp", read_only)
    with pytest.raises(OSError) as raised:
        atomic_write(files["out"], lambda temporary: None)
    assert raised.value.filename == str(files["out"]) and raised.value.errno == errno.EROFS
    if os.geteuid() != 0:  # root writes into read-only folders: the permission check cannot be seen as root
        monkeypatch.undo()
        files["folder"].joinpath("ro").mkdir(mode=0o555)
        status, _, err = run(capsys, *infer_argv({**files, "out": files["folder"] / "ro" / "t.nc"}))
        assert_one_line_error(status, err, "is not writable")


def test_a_real_full_tmpfs(files, capsys, tmp_path):
    if shutil.which("mount") is None:
        pytest.skip("no mount command")
    mount_point = tmp_path / "small"
    mount_point.mkdir()
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=16k", "tmpfs", str(mount_point)], capture_output=True
    ).returncode
    if mounted != 0:
        pytest.skip("mounting a tmpfs is not allowed here")
    try:
        out = mount_point / "demos.csv"
        status, _, err = run(
            capsys, "simulate", "--env", files["env"], "--trajectories", 4000, "--beta", 1, "--seed", 0, "--out", out
        )
        assert_one_line_error(status, err, f"{out}: No space left on device")
        assert os.listdir(mount_point) == []
    finally:
        subprocess.run(["umount", str(mount_point)], check=False)


# --------------------------------------------------------------------------- kill -9 in the write path

_WRITER = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    import bicrl.io.atomic_writes as safety

    folder, stop_at = Path(sys.argv[1]), sys.argv[2]
    real_commit = safety._commit

    def point(name):
        print(name, flush=True)
        if name == stop_at:
            time.sleep(60)  # killed here

    def commit(staged):
        point("before-renames")
        real_commit(staged)
        point("after-renames")

    safety._commit = commit

    def writer(index):
        def write(temporary):
            temporary.write_text("new %d, first half " % index)
            point("staging-%d" % index)
            with open(temporary, "a") as handle:
                handle.write("second half")
        return write

    safety.atomic_write_all([(folder / name, writer(i)) for i, name in enumerate(("a.nc", "b.csv"))])
    point("done")
    """
)
KILL_POINTS = ["staging-0", "staging-1", "before-renames", "after-renames"]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kill_9_at_a_point_of_the_write_path_leaves_all_old_or_all_new(tmp_path, seed):
    stop_at = KILL_POINTS[int(np.random.default_rng(seed).integers(len(KILL_POINTS)))]
    for name in ("a.nc", "b.csv"):
        (tmp_path / name).write_text(f"old {name}")
    (tmp_path / ".a.12345678.tmp.nc.keep").write_text("not a temporary of a.nc")
    (tmp_path / ".other.abcdefgh.tmp.nc").write_text("a temporary of another output")
    process = subprocess.Popen(
        [sys.executable, "-c", _WRITER, str(tmp_path), stop_at], stdout=subprocess.PIPE, text=True
    )
    with process.stdout:
        for line in process.stdout:
            if line.strip() == stop_at:
                process.send_signal(signal.SIGKILL)
                break
    assert process.wait(timeout=60) == -signal.SIGKILL
    contents = {name: (tmp_path / name).read_text() for name in ("a.nc", "b.csv")}
    if stop_at == "after-renames":
        assert all(text.startswith("new ") and text.endswith("second half") for text in contents.values())
    else:
        assert contents == {"a.nc": "old a.nc", "b.csv": "old b.csv"}
    # The next run cleans this output's temporaries, and nothing else.
    for name in ("a.nc", "b.csv"):
        remove_stale_temporaries(tmp_path / name)
    assert hidden_entries(tmp_path) == [".a.12345678.tmp.nc.keep", ".other.abcdefgh.tmp.nc"]


def test_infer_removes_the_temporaries_a_killed_run_left(files, capsys):
    out = files["out"]
    stale = [
        files["folder"] / ".t.nc.checkpoint.k3_x9zq0.tmp.npz",  # a checkpoint being written at kill -9
        files["folder"] / ".t.abcdefgh.tmp.nc",  # the posterior being written
    ]
    kept = [files["folder"] / ".u.abcdefgh.tmp.nc", files["folder"] / ".t.nc.checkpoint.npz.old"]
    for path in stale + kept:
        path.write_bytes(b"x" * 100)
    files["demos"].unlink()  # stop the command right after the clean-up, before any work
    status, _, err = run(capsys, *infer_argv(files))
    assert_one_line_error(status, err, "demos.csv: cannot read")
    assert not any(path.exists() for path in stale)
    assert all(path.exists() for path in kept)
    assert not out.exists()


def test_checkpoint_every_too_small_is_refused_with_the_minimum(files, capsys):
    argv = infer_argv(files, "--checkpoint-every", 1)
    argv[argv.index("--steps") + 1] = 5000
    status, _, err = run(capsys, *argv)
    assert_one_line_error(status, err, "--checkpoint-every: 1 would write 5000 checkpoints")
    assert "use --checkpoint-every 50 or more" in err
