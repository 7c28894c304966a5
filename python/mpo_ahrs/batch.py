"""Many logs at once: ``mpo-ahrs estimate``, ``compare`` and ``calibrate ...`` over a folder, a
glob or a list of logs, on the benchmark's executor (:class:`mpo_ahrs.bench.runner.Executor`: a
local Dask cluster by default, an existing one with ``--scheduler ADDRESS``, or this process
with ``--workers 0``).

Each log is one job: the same command as for a single log, run for that log alone, with its
output (estimate file, calibration artefact, comparison JSON and plots) in the output folder
under the log's file name. A job's result (exit status, what the command printed, the output
file) is cached under a key made of the command's options, the log's name, size and
modification time and a digest of the package's code: a run that is interrupted resumes where
it stopped, and a log whose output file is gone is redone. A log that fails (bad data, a
calibration refused) is a result too: its error message is reported in the summary, and the
other logs go on.
"""

from __future__ import annotations

import argparse
import contextlib
import glob
import hashlib
import io
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from .log import LogError

__all__ = ["LogJob", "expand_logs", "run_log_job", "run_batch", "add_batch_options", "format_summary", "enable_batch",
           "per_log_argv"]

#: Commands that run over many logs, and the suffix of each one's per-log output file.
OUTPUT_SUFFIX = {"estimate": ".h5", "compare": ".json", "calibrate": ".json"}

#: Files in a folder that are not logs (a mapping file lives beside its CSV).
_NOT_LOGS = (".toml", ".json", ".md", ".txt", ".png", ".yaml", ".yml")


def expand_logs(items: Sequence[str]) -> list[Path]:
    """The log files that ``items`` name: files as they are, folders by the files they hold
    (not descending; mapping and other non-log files left out), glob patterns by their
    matches. Raises ``LogError`` for an item that names nothing."""
    out: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            found = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() not in _NOT_LOGS
                           and not f.name.startswith("."))
        elif p.is_file():
            found = [p]
        else:
            found = sorted(Path(m) for m in glob.glob(item, recursive=True) if Path(m).is_file())
        if not found:
            raise LogError(f"{item}: no such log file, folder or matching file")
        out += found
    return list(dict.fromkeys(out))


@dataclass(frozen=True)
class LogJob:
    """One command over one log: ``argv`` is the command line with ``{log}`` and ``{output}``
    where the log and its output file go; ``output`` the output file (or folder for compare's
    plots) of this log."""

    command: str
    argv: tuple[str, ...]
    log: str
    output: str

    @property
    def group(self) -> str:
        return self.command

    @property
    def cost(self) -> float:
        return float(os.path.getsize(self.log))

    def key(self) -> str:
        from .bench.algorithms import version

        st = os.stat(self.log)
        ident = {"argv": self.argv, "log": os.path.abspath(self.log), "size": st.st_size, "mtime_ns": st.st_mtime_ns,
                 "output": os.path.abspath(self.output), "version": version("ekf")}
        return hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:32]

    def command_line(self) -> list[str]:
        return [a.replace("{log}", self.log).replace("{output}", self.output) for a in self.argv]


def run_log_job(job: LogJob) -> dict[str, Any]:
    """Run one job in this process; the result holds the exit status, what the command printed
    (``stdout``; compare's JSON parsed in ``report``) and the error message if it failed."""
    from .cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(job.command_line())
        except SystemExit as e:  # argparse: a usage error
            code = int(e.code or 0)
    text = out.getvalue()
    said = err.getvalue().strip()
    result: dict[str, Any] = {"log": job.log, "command": job.command, "status": code, "output": job.output,
                              "stdout": text, "warnings": said if code == 0 else "", "error": said if code else None}
    if code == 0 and job.command == "compare":
        report = json.loads(text)
        Path(job.output).write_text(json.dumps(report, indent=2))
        result["report"] = report
    return result


def _output_for(command: str, log: Path, out_dir: Path, taken: set[str]) -> Path:
    """``out_dir/<log's stem><suffix>``; the parent folder's name is added when two logs share
    a stem."""
    stem = log.stem if log.stem not in taken else f"{log.parent.name}_{log.stem}"
    taken.add(stem)
    return out_dir / f"{stem}{OUTPUT_SUFFIX[command]}"


def run_batch(command: str, argv: Sequence[str], logs: Sequence[Path], out_dir: Path, *, workers: int = 2,
              scheduler: str | None = None, cache_dir: Path | None = None, progress: bool = True
              ) -> list[dict[str, Any]]:
    """Run ``argv`` (a command line with ``{log}`` and ``{output}`` placeholders) for every log,
    outputs in ``out_dir``; returns the results in the order of ``logs``."""
    from .bench.runner import Executor

    out_dir.mkdir(parents=True, exist_ok=True)
    taken: set[str] = set()
    jobs = [LogJob(command, tuple(argv), str(log), str(_output_for(command, log, out_dir, taken))) for log in logs]
    with Executor(cache_dir=cache_dir, workers=workers, scheduler=scheduler, progress=progress) as ex:
        if cache_dir is not None:
            # A cached success whose output file has gone is redone.
            for j in jobs:
                p = ex._path(j)
                if p is not None and p.is_file() and not Path(j.output).exists():
                    p.unlink()
        return ex.run(jobs, desc=command, compute=run_log_job)


def format_summary(results: Sequence[dict[str, Any]]) -> str:
    """A Markdown table, one row per log: its status, output file and what the command said
    (compare: the RMS differences per estimator, deg)."""
    lines = ["| log | status | output | result |", "|---|---|---|---|"]
    for r in results:
        name = Path(r["log"]).name
        if r["status"] != 0:
            msg = (r["error"] or "").splitlines()[0].removeprefix("mpo-ahrs: error: ") if r["error"] \
                else f"exit status {r['status']}"
            msg = msg if len(msg) <= 200 else msg[:197] + "..."
            lines.append(f"| {name} | failed | | {msg.replace('|', '/')} |")
            continue
        if "report" in r:
            said = "; ".join(f"{k.upper()} roll {v['rms_deg']['roll']:.2f}, pitch {v['rms_deg']['pitch']:.2f}, "
                             f"yaw {v['rms_deg']['yaw']:.2f}" for k, v in r["report"]["estimators"].items())
        else:
            said = " ".join(r["stdout"].split())
        lines.append(f"| {name} | ok | {Path(r['output']).name} | {said.replace('|', '/')} |")
    ok = sum(r["status"] == 0 for r in results)
    lines.append(f"\n{ok} of {len(results)} logs done" + ("" if ok == len(results) else f", {len(results) - ok} failed"))
    return "\n".join(lines)


def add_batch_options(p: argparse.ArgumentParser) -> None:
    """The options of a command that also runs over many logs."""
    from .bench.runner import default_cache_dir

    g = p.add_argument_group("many logs (a folder, a glob or several logs: -o is then a folder)")
    g.add_argument("--workers", type=int, default=2,
                   help="local Dask worker processes (default 2; 0: run in this process, without Dask)")
    g.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="an existing Dask scheduler (e.g. tcp://host:8786) instead of a local cluster; its workers "
                   "must import mpo_ahrs and read the logs at the same paths")
    g.add_argument("--cache", metavar="DIR", default=str(default_cache_dir().parent / "batch"),
                   help="per-log results, so that an interrupted run resumes (default %(default)s)")
    g.add_argument("--no-cache", action="store_true", help="redo every log, store nothing")
    g.add_argument("--summary", metavar="FILE", default=None,
                   help="also write the summary table (Markdown) and the per-log results (FILE.json) there")


#: Batch options: those that take a value, and the flags.
_BATCH_VALUED = ("--workers", "--scheduler", "--cache", "--summary", "--results")
_BATCH_FLAGS = ("--no-cache",)


def per_log_argv(argv: Sequence[str], logs: Sequence[str], command: str) -> list[str]:
    """The command line for one log, from the one given for many: the logs replaced by one
    ``{log}``, the output by ``{output}``, the batch options left out (they do not change a
    log's result, so they are not part of its cache key); compare prints JSON."""
    out: list[str] = []
    placed = False
    tokens = iter(argv)
    for tok in tokens:
        name = tok.split("=", 1)[0]
        if name in _BATCH_VALUED or name in ("-o", "--output"):
            if "=" not in tok:
                next(tokens, None)
            if name in ("-o", "--output"):
                out += ["-o", "{output}"]
            continue
        if tok in _BATCH_FLAGS:
            continue
        if tok in logs:
            if not placed:
                out.append("{log}")
                placed = True
            continue
        out.append(tok)
    if command == "compare" and "--json" not in out:
        out.append("--json")
    if command == "estimate" and "-q" not in out and "--quiet" not in out:
        out.append("-q")  # no progress bar per log: the batch has its own
    return out


def enable_batch(p: argparse.ArgumentParser, command: str) -> None:
    """Let the subcommand parser ``p`` (whose positional ``log`` names one log) take several
    logs, folders or globs, and run over them all (``run_batch``) when it gets more than one
    file."""
    for action in p._actions:
        if action.dest == "log":
            # A log that may be left out (read through --mapping) stays optional.
            action.nargs = "*" if action.nargs == "?" else "+"
            action.help = (action.help or "") + "; or several, a folder or a glob, run as a batch"
    add_batch_options(p)
    if command == "compare":
        p.add_argument("--results", metavar="DIR", default="compare-results",
                       help="many logs: folder of the per-log comparison JSON (default %(default)s)")
    single = p.get_default("func")

    def run(a: argparse.Namespace) -> int:
        if not a.log:
            a.log = None
            return single(a)
        if len(a.log) == 1 and Path(a.log[0]).is_file():
            a.log = a.log[0]
            return single(a)
        return _run_many(a, command)

    p.set_defaults(func=run, batch_command=command)


def _run_many(a: argparse.Namespace, command: str) -> int:
    logs = expand_logs(a.log)
    out_dir = Path(a.results if command == "compare" else a.output)
    if out_dir.suffix and not out_dir.is_dir():
        raise LogError(f"-o {out_dir}: with many logs the output is a folder (one file per log in it)")
    argv = per_log_argv(a.argv, a.log, command)
    results = run_batch(command, argv, logs, out_dir, workers=a.workers, scheduler=a.scheduler,
                        cache_dir=None if a.no_cache else Path(a.cache), progress=not getattr(a, "quiet", False))
    table = format_summary(results)
    print(table)
    if a.summary:
        Path(a.summary).write_text(table + "\n")
        Path(f"{a.summary}.json").write_text(json.dumps(results, indent=2))
    return 0 if all(r["status"] == 0 for r in results) else 2
