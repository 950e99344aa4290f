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
def test_every_block_of_the_tutorial_runs(tmp_path):
    bindir = str(Path(sys.executable).parent)
    env = {**os.environ, "PATH": bindir + os.pathsep + os.environ.get("PATH", "")}
    for i, (kind, code) in enumerate(_blocks()):
        cmd = [sys.executable, "-c", code] if kind == "python" else ["bash", "-e", "-c", code]
        res = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=600, env=env)
        assert res.returncode == 0, f"block {i} ({kind}) failed:\n{code}\n{res.stderr[-3000:]}"
    assert (tmp_path / "evaluation" / "summary.md").exists() and (tmp_path / "estimates.nc").exists()
