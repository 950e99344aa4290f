"""docs/tutorial.md runs as written: its python and bash blocks, in order, in a fresh folder."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "tutorial.md"


def _blocks():
    return re.findall(r"```(python|bash)\n(.*?)```", DOC.read_text(), flags=re.S)


def test_the_tutorial_has_its_steps():
    kinds = [k for k, _ in _blocks()]
    assert kinds.count("bash") >= 3 and kinds.count("python") >= 3


@pytest.mark.slow
def test_every_block_of_the_tutorial_runs(tmp_path, monkeypatch):
    """The bash blocks as a user's shell runs them (the ``dualest`` command: real processes); the python blocks in
    this interpreter, each in a fresh namespace, in the tutorial's folder (a new interpreter per block would only
    add its imports)."""
    bindir = str(Path(sys.executable).parent)
    env = {**os.environ, "PATH": bindir + os.pathsep + os.environ.get("PATH", "")}
    monkeypatch.chdir(tmp_path)
    for i, (kind, code) in enumerate(_blocks()):
        if kind == "python":
            exec(compile(code, f"docs/tutorial.md, block {i}", "exec"), {"__name__": "__main__"})
            continue
        res = subprocess.run(["bash", "-e", "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=600,
                             env=env)
        assert res.returncode == 0, f"block {i} ({kind}) failed:\n{code}\n{res.stderr[-3000:]}"
    assert (tmp_path / "evaluation" / "summary.md").exists() and (tmp_path / "estimates.nc").exists()
