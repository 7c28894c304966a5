"""MkDocs hook: tables of every estimator setting and status flag, built from the code itself.

A page writes ``<!-- settings: ekf -->`` (or mpo, eskf, esmpo) or ``<!-- flags -->``; the hook puts
there a table whose names and defaults come from the compiled core (``setting_names()``,
``settings()``, ``FLAGS``) and whose meanings are the doc comments of the Rust fields and constants
that define them, so the documentation cannot drift from what the code does.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CORE_SRC = ROOT / "crates" / "core" / "src"
MARKER = re.compile(r"<!--\s*(settings:\s*(\w+)|flags)\s*-->")
# A run of `///` lines followed by a field `pub name:` or a constant `pub const NAME: u32`.
DOC_ITEM = re.compile(r"((?:^[ \t]*///[^\n]*\n)+)(?:^[ \t]*#\[[^\n]*\n)*^[ \t]*pub (?:const )?(\w+)\s*:", re.M)


def _rust_docs() -> dict[str, str]:
    docs: dict[str, str] = {}
    for path in sorted(CORE_SRC.rglob("*.rs")):
        for m in DOC_ITEM.finditer(path.read_text(encoding="utf-8")):
            text = " ".join(line.strip()[3:].strip() for line in m.group(1).splitlines())
            docs.setdefault(m.group(2), text)
    return docs


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _default(value: object) -> str:
    if isinstance(value, float):
        return "inf" if math.isinf(value) else f"{value:.6g}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_default(v) for v in value) + "]"
    return str(value)


def _settings_table(estimator: str, docs: dict[str, str]) -> str:
    from mpo_ahrs.estimate import ESTIMATORS

    cls = ESTIMATORS[estimator]
    defaults = cls().settings()
    rows = ["| setting | default | meaning |", "|---|---|---|"]
    for name in cls.setting_names():
        meaning = docs.get(name)
        if meaning is None:
            raise KeyError(f"setting {estimator}.{name} has no doc comment in crates/core/src")
        rows.append(f"| `{name}` | `{_default(defaults[name])}` | {_cell(meaning)} |")
    return "\n".join(rows)


def _flags_table(docs: dict[str, str]) -> str:
    from mpo_ahrs import _core

    rows = ["| flag | bit | meaning |", "|---|---|---|"]
    for name, bit in sorted(_core.FLAGS.items(), key=lambda kv: kv[1]):
        meaning = docs.get(name)
        if meaning is None:
            raise KeyError(f"flag {name} has no doc comment in crates/core/src")
        rows.append(f"| `{name}` | {int(bit).bit_length() - 1} | {_cell(meaning)} |")
    return "\n".join(rows)


def on_page_markdown(markdown: str, page, config, files) -> str:  # noqa: ARG001 (MkDocs hook signature)
    if not MARKER.search(markdown):
        return markdown
    docs = _rust_docs()

    def table(m: re.Match[str]) -> str:
        return _flags_table(docs) if m.group(1) == "flags" else _settings_table(m.group(2), docs)

    return MARKER.sub(table, markdown)
