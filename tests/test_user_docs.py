"""The user documentation: every command-line option is in docs/cli.md, the Python page's
examples run, and no page cites files outside the repository."""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from mpo_ahrs.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def _parsers(p: argparse.ArgumentParser, name: str = "mpo-ahrs"):
    yield name, p
    for action in p._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub, parser in action.choices.items():
                yield from _parsers(parser, f"{name} {sub}")


def test_cli_page_lists_every_command_and_option() -> None:
    text = (DOCS / "cli.md").read_text()
    missing = []
    for name, parser in _parsers(build_parser()):
        if f"### `{name}`" not in text:
            missing.append(name)
        section = text.split(f"### `{name}`", 1)[-1].split("\n### ", 1)[0]
        for action in parser._actions:
            for opt in action.option_strings:
                if opt not in ("-h", "--help") and f"`{opt}`" not in section:
                    missing.append(f"{name} {opt}")
    assert not missing


def test_python_page_examples_run(tmp_path) -> None:
    blocks = re.findall(r"```python\n(.*?)```", (DOCS / "python-api.md").read_text(), flags=re.S)
    assert len(blocks) >= 5
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT / "python"), os.environ.get("PYTHONPATH", "")]))
    for i, code in enumerate(blocks):
        done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, env=env,
                              timeout=600)
        assert done.returncode == 0, f"block {i}:\n{code}\n{done.stderr}"


@pytest.mark.parametrize("page", ["python-api.md", "cli.md", "calibration.md"])
def test_pages_cite_nothing_outside_the_repository(page) -> None:
    text = (DOCS / page).read_text()
    assert not re.search(r"SYSTEM\.md|SCENARIOS\.md|[Ii]ssue \d", text)
