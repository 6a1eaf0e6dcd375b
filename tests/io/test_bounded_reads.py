"""Inputs are read with bounds: no device, no unbounded text, no header that allocates what the file lacks.

Old behaviour, each refused here: ``--demos /dev/zero`` grew to 3 GB in 2 s, and a 72-byte
``.npy`` header claiming shape (10**6, 4, 10**6) raised MemoryError.
"""

from __future__ import annotations

import io
import json
import os
import threading

import numpy as np
import pytest

from bicrl.io import read_environment
from bicrl.io.bounded_reads import MAX_TEXT_BYTES, load_npy, read_bounded_bytes, read_utf8_text
from tests.cli.helpers import ENV_SPEC, PAPER_RUN, assert_one_line_error, run


def test_demos_from_a_device_are_refused_at_once(tmp_path, capsys):
    env = tmp_path / "env.json"
    env.write_text(json.dumps(ENV_SPEC))
    argv = ["infer", *PAPER_RUN, "--env", env, "--demos", "/dev/zero", "--out", tmp_path / "t.nc", "--steps", 10]
    status, _, err = run(capsys, *argv)
    assert_one_line_error(status, err, "/dev/zero: is not a regular file or a pipe (it is a device)")


def test_a_text_file_beyond_the_limit_is_refused(tmp_path):
    path = tmp_path / "demos.csv"
    path.write_bytes(b"x" * 11)
    with pytest.raises(ValueError, match=r"demos.csv: larger than the 10 bytes"):
        read_utf8_text(path, limit=10)
    path.write_bytes(b"x" * 10)
    assert read_utf8_text(path, limit=10) == "x" * 10
    assert MAX_TEXT_BYTES == 256 * 2**20  # the size docs/troubleshooting.md states


def test_an_endless_pipe_is_read_only_up_to_the_limit(tmp_path):
    fifo = tmp_path / "demos.csv"
    os.mkfifo(fifo)
    written = []

    def write_forever():
        try:
            with open(fifo, "wb") as handle:
                for _ in range(1000):  # 64 MB at most, far beyond the limit below
                    handle.write(b"y" * 65536)
                    written.append(1)
        except BrokenPipeError:
            pass  # the reader stopped: what the limit is for

    writer = threading.Thread(target=write_forever, daemon=True)
    writer.start()
    with pytest.raises(ValueError, match="larger than the 100000 bytes"):
        read_bounded_bytes(fifo, limit=100_000)
    writer.join(timeout=30)
    assert not writer.is_alive()
    assert len(written) < 1000


def _huge_header_npy(path):
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False, "shape": (10**6, 4, 10**6)})
    path.write_bytes(header.getvalue())


def test_an_npy_header_claiming_more_than_the_file_holds_is_refused(tmp_path):
    array_path = tmp_path / "p.npy"
    _huge_header_npy(array_path)
    assert array_path.stat().st_size < 200
    with pytest.raises(ValueError, match=r"array of shape \(1000000, 4, 1000000\) \(float64\): 32000000000000 bytes"):
        load_npy(array_path)
    spec = {
        "type": "tabular",
        "transitions": "p.npy",
        "rewards": [0.0],
        "terminal": [],
        "start": [0],
        "gamma": 0.9,
    }
    env = tmp_path / "env.json"
    env.write_text(json.dumps(spec))
    with pytest.raises(ValueError, match=r"env.json: transitions: cannot read .*p.npy: array of shape"):
        read_environment(env)


def test_a_valid_npy_still_loads(tmp_path):
    path = tmp_path / "p.npy"
    np.save(path, np.eye(3))
    np.testing.assert_array_equal(load_npy(path), np.eye(3))
    (tmp_path / "q.npy").write_bytes(path.read_bytes()[:-8])  # cut: one value short
    with pytest.raises(ValueError, match="72 bytes declared, but the file holds only 64"):
        load_npy(tmp_path / "q.npy")
