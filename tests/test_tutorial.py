"""docs/tutorial.md runs: its ```python blocks, in order, in one namespace, in a fresh folder."""

import re
from pathlib import Path

import pytest

TUTORIAL = Path(__file__).resolve().parent.parent / "docs" / "tutorial.md"


def tutorial_blocks(text: str) -> list[str]:
    """The code of the ```python fenced blocks of a Markdown text, in order."""
    return re.findall(r"^```python\n(.*?)^```$", text, flags=re.DOTALL | re.MULTILINE)


def test_the_tutorial_finds_its_blocks():
    assert tutorial_blocks("text\n```python\na = 1\n```\n```json\n{}\n```\n```python\nb = 2\n```\n") == [
        "a = 1\n",
        "b = 2\n",
    ]


# 1-2 minutes of compilation (each inference compiles afresh for its priors): with the slow tests, which CI runs.
@pytest.mark.slow
def test_the_tutorial_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    blocks = tutorial_blocks(TUTORIAL.read_text())
    assert len(blocks) >= 8
    namespace: dict = {}
    for number, block in enumerate(blocks, start=1):
        # The block's number in the traceback says which one failed.
        exec(compile(block, f"{TUTORIAL.name}, block {number}", "exec"), namespace)
    for figure in ("constraint_map.png", "penalty.png", "ppc.png", "planning.png"):
        assert (tmp_path / figure).stat().st_size > 10_000, figure
