"""The README's Python snippets run as written, and every script in examples/ runs."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("*.py"))


def _run(args: list[str], **kw) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT / "python"), os.environ.get("PYTHONPATH", "")]),
               MPLBACKEND="Agg")
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, env=env, timeout=900, **kw)


def test_readme_python_snippets_run_as_written(tmp_path) -> None:
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)
    assert blocks
    for i, code in enumerate(blocks):
        script = tmp_path / f"readme_{i}.py"
        script.write_text(code)
        # From the repository root, as a reader of the README would run it (it reads ../shared).
        done = _run([str(script)], cwd=ROOT)
        assert done.returncode == 0, f"README python block {i}:\n{code}\n{done.stderr}"


def test_every_example_is_run_here() -> None:
    assert {p.name for p in EXAMPLES} == {"own_csv.py", "streaming.py", "calibration.py", "ulog.py"}


@pytest.mark.parametrize("script", EXAMPLES, ids=lambda p: p.name)
def test_example_runs(script: Path, tmp_path) -> None:
    done = _run([str(script), *([str(tmp_path)] if script.name in ("own_csv.py", "calibration.py") else [])],
                cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip()
