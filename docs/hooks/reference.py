"""MkDocs hook: tables of every estimator setting and status flag, built from the code itself, and
the results pages' tables, built from the benchmark commands' results files.

A page writes ``<!-- settings: ekf -->`` (or mpo, eskf, esmpo) or ``<!-- flags -->``; the hook puts
there a table whose names and defaults come from the compiled core (``setting_names()``,
``settings()``, ``FLAGS``) and whose meanings are the doc comments of the Rust fields and constants
that define them, so the documentation cannot drift from what the code does.

A setting's meaning is looked up in the estimator's settings struct first, then in the structs it
nests (``pub aiding: AidingSettings``), so that a name two structs share (``alpha``, ``q_scale``)
gets the text of the estimator that uses it, and a setting is never described by an unrelated field
of the same name elsewhere (``Output::gyro_bias``). Every undocumented setting or flag is listed in
one error, so that one build shows everything that is missing.

A page writes ``<!-- results: TABLE FILE[:ALG,...] ... -->`` for a table of benchmark figures from
the files in ``docs/results`` (see ``mpo_ahrs.bench.results``), with where they come from.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CORE_SRC = ROOT / "crates" / "core" / "src"
#: The benchmark commands' results files that the results pages' tables are built from.
RESULTS_DIR = ROOT / "docs" / "results"
MARKER = re.compile(r"<!--\s*(settings:\s*(\w+)|flags)\s*-->")
#: The settings struct of each estimator in the core (type aliases resolved).
TOP_STRUCT = {"ekf": "FilterSettings", "mpo": "MpoSettings", "eskf": "EsSettings", "esmpo": "EsmpoSettings"}
#: Settings the Python binding splits out of one core field: ``gain_policy`` and ``gain_param``
#: are the variant and the parameter of ``policy: GainPolicy``, documented together there.
BINDING_FIELD = {"gain_policy": "policy", "gain_param": "policy"}
#: Doc text that must not reach users: files that are not in the repository.
FOREIGN_REFERENCE = re.compile(r"SYSTEM\.md|SCENARIOS\.md")

DOC = r"((?:^[ \t]*///[^\n]*\n)*)(?:^[ \t]*#\[[^\n]*\n)*"
STRUCT = re.compile(r"^[ \t]*pub struct (\w+)\s*\{(.*?)^\}", re.M | re.S)
FIELD = re.compile(DOC + r"^[ \t]*pub (\w+)\s*:\s*([^,\n]+)", re.M)
FLAG = re.compile(DOC + r"^[ \t]*pub const (\w+)\s*:\s*u32\b", re.M)


def _text(doc: str) -> str:
    return " ".join(line.strip()[3:].strip() for line in doc.splitlines())


class RustDocs:
    """The doc comments of the core's settings structs and status-flag constants."""

    def __init__(self, src: Path = CORE_SRC) -> None:
        #: struct name -> [(field, type, doc text or "")]
        self.structs: dict[str, list[tuple[str, str, str]]] = {}
        #: flag name -> doc text or ""
        self.flags: dict[str, str] = {}
        for path in sorted(src.rglob("*.rs")):
            source = path.read_text(encoding="utf-8")
            for s in STRUCT.finditer(source):
                body = s.group(2) + "\n"
                self.structs[s.group(1)] = [(f.group(2), f.group(3).strip().split("::")[-1], _text(f.group(1)))
                                            for f in FIELD.finditer(body)]
            for f in FLAG.finditer(source):
                self.flags.setdefault(f.group(2), _text(f.group(1)))

    def setting(self, estimator: str, name: str) -> str:
        """The doc text of setting ``name`` of ``estimator`` ("" when undocumented)."""
        field = BINDING_FIELD.get(name, name)
        queue, seen = [TOP_STRUCT[estimator]], set()
        while queue:  # breadth first: the estimator's own fields before those of nested structs
            struct = queue.pop(0)
            if struct in seen or struct not in self.structs:
                continue
            seen.add(struct)
            for fname, ftype, doc in self.structs[struct]:
                if fname == field and ftype not in self.structs:
                    return doc
            queue.extend(ftype for _, ftype, _ in self.structs[struct] if ftype in self.structs)
        return ""


def _estimators() -> dict:
    from mpo_ahrs.estimate import ESTIMATORS

    return ESTIMATORS


def problems(docs: RustDocs) -> list[str]:
    """Every setting (with the estimators that have it) and every flag without a usable doc comment."""
    from mpo_ahrs import _core

    found: dict[str, list[str]] = {}  # problem -> estimators
    for estimator, cls in _estimators().items():
        for name in cls.setting_names():
            text = docs.setting(estimator, name)
            if not text:
                core = f" (core field `{BINDING_FIELD[name]}`)" if name in BINDING_FIELD else ""
                found.setdefault(f"setting {name}{core}: no doc comment", []).append(estimator)
            elif FOREIGN_REFERENCE.search(text):
                found.setdefault(f"setting {name}: its doc comment cites a file users do not have: {text!r}",
                                 []).append(estimator)
    out = [f"{p} ({', '.join(e)})" for p, e in found.items()]
    for name in _core.FLAGS:
        text = docs.flags.get(name, "")
        if not text:
            out.append(f"flag {name}: no doc comment")
        elif FOREIGN_REFERENCE.search(text):
            out.append(f"flag {name}: its doc comment cites a file users do not have: {text!r}")
    return out


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _default(value: object) -> str:
    if isinstance(value, float):
        return "inf" if math.isinf(value) else f"{value:.6g}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_default(v) for v in value) + "]"
    return str(value)


def settings_table(estimator: str, docs: RustDocs) -> str:
    cls = _estimators()[estimator]
    defaults = cls().settings()
    rows = ["| setting | default | meaning |", "|---|---|---|"]
    for name in cls.setting_names():
        rows.append(f"| `{name}` | `{_default(defaults[name])}` | {_cell(docs.setting(estimator, name))} |")
    return "\n".join(rows)


def flags_table(docs: RustDocs) -> str:
    from mpo_ahrs import _core

    rows = ["| flag | bit | meaning |", "|---|---|---|"]
    for name, bit in sorted(_core.FLAGS.items(), key=lambda kv: kv[1]):
        rows.append(f"| `{name}` | {int(bit).bit_length() - 1} | {_cell(docs.flags[name])} |")
    return "\n".join(rows)


def results_tables(markdown: str, src_path: str) -> str:
    """The page with each ``<!-- results: TABLE FILE... -->`` replaced by the table built from the
    benchmark results files in ``docs/results`` (``mpo_ahrs.bench.results``), and each
    ``<!-- broad: ... -->``, ``<!-- speed: ... -->`` or ``<!-- paper: ... -->`` by that figure."""
    from mkdocs.exceptions import PluginError

    from mpo_ahrs.bench.results import (BROAD_MARKER, MARKER as RESULTS_MARKER, PAPER_MARKER, SPEED_MARKER,
                                        ResultsError, broad_value, paper_value, render, speed_value)

    noted: set[str] = set()  # the files whose provenance the page already gives

    def replace(get):
        def sub(m: re.Match[str]) -> str:
            try:
                return get(*m.groups(), RESULTS_DIR, src_path)
            except ResultsError as e:
                raise PluginError(str(e)) from e
        return sub

    def table(name: str, args: str, results_dir: Path, page: str) -> str:
        return render(name, args, results_dir, page, noted)

    for marker, get in ((RESULTS_MARKER, table), (BROAD_MARKER, broad_value), (SPEED_MARKER, speed_value),
                        (PAPER_MARKER, paper_value)):
        markdown = re.sub(marker, replace(get), markdown)
    # A marker none of the patterns took would vanish from the page as a comment: say so instead.
    left = re.search(r"<!--\s*(?:results|broad|speed|paper):[^>]*-->", markdown)
    if left:
        raise PluginError(f"{src_path}: a results marker that is not understood: {left.group(0)}")
    return markdown


def on_page_markdown(markdown: str, page, config, files) -> str:  # noqa: ARG001 (MkDocs hook signature)
    markdown = results_tables(markdown, page.file.src_path)
    if not MARKER.search(markdown):
        return markdown
    from mkdocs.exceptions import PluginError

    docs = RustDocs()
    missing = problems(docs)
    if missing:
        raise PluginError(f"{page.file.src_path}: the settings and flags tables need a doc comment (///) in "
                          f"crates/core/src for each of these {len(missing)}:\n  " + "\n  ".join(missing))
    unknown = sorted({m.group(2) for m in MARKER.finditer(markdown) if m.group(2) and m.group(2) not in TOP_STRUCT})
    if unknown:
        raise PluginError(f"{page.file.src_path}: unknown estimator in a settings marker: {', '.join(unknown)}")

    def table(m: re.Match[str]) -> str:
        return flags_table(docs) if m.group(1) == "flags" else settings_table(m.group(2), docs)

    return MARKER.sub(table, markdown)
