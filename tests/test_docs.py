"""The documentation: the site builds with no warning, its pages render in headless Chromium with the
settings and flags tables the hook builds from the core, and the README stays short with exactly the two
set-up commands."""

from __future__ import annotations

import importlib.util
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from mpo_ahrs import _core
from mpo_ahrs.estimate import ESTIMATORS

ROOT = Path(__file__).resolve().parents[1]
SETUP_COMMANDS = [
    "make paper   # the main job: `mpo-ahrs paper` on built-in simulated data: Tables 2-4, Figures 4-9, out/paper/report.html",
    "make test    # every test: cargo test (Rust core) and pytest (Python package); .ci/run calls this",
]


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("site")
    run = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file", str(ROOT / "mkdocs.yml"),
                          "--site-dir", str(out)], capture_output=True, text=True, timeout=600, cwd=ROOT)
    log = run.stdout + run.stderr
    assert run.returncode == 0, log
    assert not re.search(r"^(WARNING|ERROR)\b", log, re.M), log
    return out


def _dom(page: Path) -> str:
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    assert chromium, "headless Chromium is part of the test set-up (make chromium)"
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars"]
    return subprocess.run([chromium, *flags, "--dump-dom", page.as_uri()], capture_output=True, text=True,
                          timeout=120).stdout


def _tables(dom: str) -> list[list[list[str]]]:
    """Every table of a rendered page as rows of cell texts (tags stripped)."""
    tables = []
    for table in re.findall(r"<table.*?</table>", dom, re.S):
        rows = [[re.sub(r"<[^>]+>", "", c).strip() for c in re.findall(r"<t[hd][^>]*>(.*?)</t[hd]>", row, re.S)]
                for row in re.findall(r"<tr.*?</tr>", table, re.S)]
        tables.append(rows)
    return tables


def test_every_page_of_the_nav_is_built_and_speaks_of_the_project(site: Path) -> None:
    nav = re.findall(r"^\s*-\s*[^:#]+:\s*([\w-]+\.md)\s*$", (ROOT / "mkdocs.yml").read_text(), re.M)
    assert {"index.md", "estimators.md", "theory.md", "conventions.md"} <= set(nav)
    for page in nav:
        html = (site / page.replace(".md", ".html")).read_text(encoding="utf-8")
        # Users have neither the project's spec files nor its issue tracker's history.
        assert "SYSTEM.md" not in html and "SCENARIOS.md" not in html, page
        assert not re.search(r"<h\d[^>]*>[^<]*\bissues? \d", html, re.I), page


def test_index_renders_with_its_headings(site: Path) -> None:
    dom = _dom(site / "index.html")
    for heading in ("mpo-ahrs", "Where to start", "Results"):
        assert re.search(rf"<h[12][^>]*>{re.escape(heading)}", dom), heading
    assert 'href="estimators.html"' in dom and 'href="theory.html"' in dom


def test_estimators_page_renders_every_setting_and_flag(site: Path) -> None:
    dom = _dom(site / "estimators.html")
    for heading in ("Which to use", "Settings", "EKF", "MPO", "ESKF", "ESMPO", "Status flags"):
        assert re.search(rf"<h[23][^>]*>{re.escape(heading)}", dom), heading
    tables = _tables(dom)
    settings = [t for t in tables if t and t[0] == ["setting", "default", "meaning"]]
    assert len(settings) == len(ESTIMATORS)
    for (name, cls), table in zip(ESTIMATORS.items(), settings):
        rows = {r[0]: r for r in table[1:]}
        assert list(rows) == list(cls.setting_names()), name
        defaults = cls().settings()
        for setting, (_, default, meaning) in rows.items():
            assert meaning, f"{name}.{setting} has no meaning"
            if isinstance(defaults[setting], bool):
                assert default == str(defaults[setting]), (name, setting)
            elif isinstance(defaults[setting], float) and default != "inf":
                assert float(default) == pytest.approx(defaults[setting], rel=1e-5), (name, setting)
    flags = [t for t in tables if t and t[0] == ["flag", "bit", "meaning"]]
    assert len(flags) == 1
    rows = {r[0]: r for r in flags[0][1:]}
    assert set(rows) == set(_core.FLAGS)
    for flag, (_, bit, meaning) in rows.items():
        assert 1 << int(bit) == _core.FLAGS[flag] and meaning, flag


def _hook():
    spec = importlib.util.spec_from_file_location("docs_reference_hook", ROOT / "docs" / "hooks" / "reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_hook_reads_each_setting_from_its_own_struct(tmp_path: Path) -> None:
    """A name two structs share is described by the estimator's own struct, then by the structs it nests;
    an undocumented field has no text, so the build's error can list it."""
    (tmp_path / "a.rs").write_text(
        "pub struct Output {\n    /// Bias estimate (rad/s).\n    pub gyro_bias: [f64; 3],\n}\n"
        "pub struct Inner {\n    /// Estimate gyro biases.\n    pub gyro_bias: bool,\n    /// Inner alpha.\n    pub alpha: f64,\n"
        "    pub quiet: f64,\n}\n"
        "pub struct MpoSettings {\n    pub filter: Inner,\n    /// Outer alpha, 1/s.\n    pub alpha: f64,\n"
        "    /// Gain policy and parameter.\n    #[allow(dead_code)]\n    pub policy: GainPolicy,\n}\n"
        "pub mod flags {\n    /// Used.\n    pub const USED: u32 = 1 << 0;\n    pub const BARE: u32 = 1 << 1;\n}\n")
    hook = _hook()
    docs = hook.RustDocs(tmp_path)
    assert docs.setting("mpo", "alpha") == "Outer alpha, 1/s."
    assert docs.setting("mpo", "gyro_bias") == "Estimate gyro biases."
    assert docs.setting("mpo", "gain_policy") == docs.setting("mpo", "gain_param") == "Gain policy and parameter."
    assert docs.setting("mpo", "quiet") == "" and docs.setting("mpo", "absent") == ""
    assert docs.flags == {"USED": "Used.", "BARE": ""}


def test_readme_is_short_and_has_exactly_the_two_setup_commands() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(readme.splitlines()) <= 200
    setup = re.search(r"^## Set-up[^\n]*\n(.*?)^## ", readme, re.S | re.M)
    assert setup, "README has a set-up section"
    block = re.search(r"```sh\n(.*?)```", setup.group(1), re.S)
    assert block and block.group(1).splitlines() == SETUP_COMMANDS
    # No other make target offered as a set-up step anywhere in the README.
    assert re.findall(r"^make \w+", readme, re.M) == ["make paper", "make test"]
    assert not re.search(r"^#+ .*\bissues? \d", readme, re.M | re.I)


def _resolve(dotted: str) -> object:
    """The object an API heading's anchor (``mpo_ahrs.Ekf``, ``mpo_ahrs.estimate.estimate``) names."""
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for attr in parts[i:]:
            obj = getattr(obj, attr)
        return obj
    raise ImportError(dotted)


def test_api_reference_documents_every_public_name(site: Path) -> None:
    """Every name of ``mpo_ahrs.__all__`` has a heading on the API page whose anchor is that very object,
    with its docstring rendered below it."""
    import mpo_ahrs

    dom = _dom(site / "api.html")
    headings = re.findall(r'<h2 id="([\w.]+)" class="doc doc-heading"', dom)
    documented: dict[str, str] = {}
    for anchor in headings:
        obj = _resolve(anchor)
        for name in mpo_ahrs.__all__:
            value = getattr(mpo_ahrs, name)
            if obj is value or (name == "__version__" and anchor == "mpo_ahrs.__version__"):
                documented[name] = anchor
    assert sorted(documented) == sorted(mpo_ahrs.__all__)
    for name, anchor in documented.items():
        section = re.split(r"<h[23] id=", dom.split(f'id="{anchor}"', 1)[1], maxsplit=1)[0]
        assert re.search(r'class="doc doc-contents[^"]*"[^>]*>\s*<p>\w', section), name


def test_public_docstrings_document_every_parameter() -> None:
    """The docstrings are Google style (the API page parses them so): every parameter of a public function or
    method has its line under ``Args:``, every function says what it returns unless it returns None."""
    import inspect

    import mpo_ahrs

    def check(label: str, f) -> None:
        doc = inspect.getdoc(f) or ""
        assert doc, f"{label}: no docstring"
        sig = inspect.signature(f)
        params = [p for p in sig.parameters.values() if p.name not in ("self", "cls")]
        if params:
            args = re.search(r"^Args:\n((?:    .*\n?|\n)*)", doc, re.M)
            assert args, f"{label}: no Args section"
            for p in params:
                star = {inspect.Parameter.VAR_KEYWORD: "**", inspect.Parameter.VAR_POSITIONAL: "*"}.get(p.kind, "")
                assert re.search(rf"^    {re.escape(star + p.name)}:", args.group(1), re.M), f"{label}: {p.name}"
        if sig.return_annotation not in ("None", None, inspect.Signature.empty) and not inspect.isclass(f):
            assert re.search(r"^(Returns|Yields):", doc, re.M), f"{label}: no Returns section"

    for name in mpo_ahrs.__all__:
        obj = getattr(mpo_ahrs, name)
        if inspect.isfunction(obj):
            check(name, obj)
    for method in ("process", "update_imu", "update_mag", "update_gps", "output", "settings", "stats",
                   "setting_names"):
        check(f"Estimator.{method}", getattr(mpo_ahrs.Estimator, method))
    check("Estimator", _class_doc(mpo_ahrs.Estimator))


def _class_doc(cls):
    """A callable whose docstring is the class's and whose signature is its constructor's (Google style documents
    a constructor's arguments in the class docstring)."""
    import inspect

    def constructor(*args, **kwargs):
        pass

    constructor.__doc__ = cls.__doc__
    constructor.__signature__ = inspect.signature(cls)
    return constructor


def test_results_pages_render_the_results_files(site: Path) -> None:
    """The results pages' tables in the browser hold the figures of the committed results files."""
    import json

    results = ROOT / "docs" / "results"
    cv = json.loads((results / "broad-cv.json").read_text())
    tables = _tables(_dom(site / "results-broad.html"))
    (table,) = [t for t in tables if t and t[0][:3] == ["algorithm", "parameters", "9D total"]]
    runs = {(r["label"], r["config"], r["dim"]): r for r in cv["runs"]}
    vqf = [row for row in table[1:] if row[0] == "VQF"]
    for row, config in zip(vqf, ("cv", "default"), strict=True):
        nine, six = runs[("VQF", config, "9D")]["groups"], runs[("VQF", config, "6D")]["groups"]
        assert row[2:] == [f"{v:.3f}" for v in (nine["all_trials"]["total"], nine["all_trials"]["heading"],
                                                nine["all_trials"]["inclination"], nine["undisturbed"]["total"],
                                                nine["disturbed"]["total"], six["all_trials"]["inclination"])]
    assert len(table) == 1 + 2 * 6
    speed = json.loads((results / "speed.json").read_text())["results"]
    (table,) = [t for t in _tables(_dom(site / "results-speed.html")) if t and t[0][:2] == ["algorithm", "samples"]]
    assert {row[0]: float(row[2]) for row in table[1:]} == {
        case: round(r["samples_per_s_cpu"] / 1e6, 4) for case, r in speed.items()}
    paper = json.loads((results / "paper.json").read_text())
    (table,) = [t for t in _tables(_dom(site / "results-paper.html")) if t and t[0][0] == "Table 3, car"]
    ekf = next(row for row in table if row[0] == "ours EKF")
    assert float(ekf[1].split("±")[0]) == pytest.approx(paper["tables"]["car"]["rows"]["EKF"]["mean"][0][0], abs=5e-4)
