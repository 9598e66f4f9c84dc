"""`pushpick report`: run the experiments and benches the README quotes, and write the results.

Each :class:`Experiment` is one ``pushpick … --json`` command, run once per seed in a fresh
process (the exact command a reader can re-run), its JSON kept in ``DIR/<key>.json``. Each
:class:`Figure` reduces those runs to one number and compares it with its target.
``DIR/results.md`` is a table per area: what was run, the command, the figure, the target, met or
missed, under one header line with the commit, the date, the CPU count and the load.
"""

from __future__ import annotations

import json
import math
import os
import shlex
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, NamedTuple

Runs = list[dict[str, Any]]


class Share(NamedTuple):
    """k of n runs: shown as "k of n", judged as the fraction k / n."""

    k: int
    n: int

    def __float__(self) -> float:
        return self.k / self.n if self.n else 0.0


@dataclass(frozen=True)
class Figure:
    """One number reduced from an experiment's runs, with its target."""

    label: str
    value: Callable[[Runs], Any]
    fmt: str  # e.g. "{:.2f} mm"; the value is scaled by `scale` first (a Share shows "k of n")
    target: str = ""  # human text, e.g. "≤ 3 mm"; empty: reported, no target
    met: Callable[[Any], bool] | None = None
    scale: float = 1.0


@dataclass(frozen=True)
class Experiment:
    """One command (``{seed}`` and ``{out}`` are filled in), run for each seed."""

    key: str
    area: str
    what: str
    command: str
    figures: tuple[Figure, ...]
    seeds: tuple[int, ...] = (0,)
    quick_seeds: tuple[int, ...] | None = None  # None: the same as `seeds`
    quick_command: str | None = None  # None: the same as `command`
    in_quick: bool = True  # False: only the full run has this row
    timeout_s: float = 3600.0


@dataclass(frozen=True)
class Outcome:
    """What running one experiment gave: its runs, or why it failed."""

    experiment: Experiment
    command: str
    seeds: tuple[int, ...]
    runs: Runs
    error: str = ""
    wall_s: float = 0.0
    values: dict[str, Any] = field(default_factory=dict)
    stamp: dict[str, Any] = field(default_factory=dict)  # commit, date, cpus, load at the start
    cpu_s: float = 0.0  # user + system of the runs and the processes they waited for


# ---------------------------------------------------------------------- reducers
def at(run: dict[str, Any], path: str) -> Any:
    """The value at a dotted path (`a.b.0.c`) of one run's JSON."""
    cur: Any = run
    for part in path.split("."):
        cur = cur[int(part)] if isinstance(cur, list) else cur[part]
    return cur


def one(path: str) -> Callable[[Runs], Any]:
    """The value at `path` of the only run."""
    return lambda runs: at(runs[0], path)


def count(pred: Callable[[dict[str, Any]], bool]) -> Callable[[Runs], int]:
    """How many runs satisfy `pred`."""
    return lambda runs: sum(1 for r in runs if pred(r))


def share(pred: Callable[[dict[str, Any]], bool]) -> Callable[[Runs], Share]:
    """How many of the runs satisfy `pred`, as a Share."""
    return lambda runs: Share(sum(1 for r in runs if pred(r)), len(runs))


def worst(path: str, absolute: bool = False) -> Callable[[Runs], float]:
    """The largest value (or |value|) at `path` over the runs."""
    return lambda runs: max(abs(at(r, path)) if absolute else at(r, path) for r in runs)


def best(path: str) -> Callable[[Runs], float]:
    """The smallest value at `path` over the runs."""
    return lambda runs: min(at(r, path) for r in runs)


def le(bound: float) -> Callable[[Any], bool]:
    """Met when the value (a Share: its fraction) is at most `bound`."""
    return lambda v: float(v) <= bound


def ge(bound: float) -> Callable[[Any], bool]:
    """Met when the value (a Share: its fraction) is at least `bound`."""
    return lambda v: float(v) >= bound


# ---------------------------------------------------------------------- running
def _argv(command: str, seed: int, out: Path) -> list[str]:
    text = command.format(seed=seed, out=shlex.quote(str(out)))
    return [sys.executable, "-m", "server.cli", *shlex.split(text)]


class _Proc(NamedTuple):
    returncode: int | None  # None: killed at the timeout
    stdout: str
    stderr: str
    cpu_s: float


def _run(argv: list[str], timeout_s: float) -> _Proc:
    """Run `argv` to its end, or kill it after `timeout_s`; with its CPU time.

    The output goes to files and the child is reaped by ``os.wait4``, whose resource usage is
    the child's own (and its waited-for children's): on a shared machine wall time moves with
    the load, CPU time much less, and experiments run in threads side by side.
    """
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(argv, stdout=out, stderr=err, text=True)
        killed = threading.Event()

        def kill() -> None:
            killed.set()
            proc.kill()

        timer = threading.Timer(timeout_s, kill)
        timer.start()
        try:
            _, status, usage = os.wait4(proc.pid, 0)
        finally:
            timer.cancel()
        proc.returncode = os.waitstatus_to_exitcode(status)  # reaped here, not by Popen
        out.seek(0)
        err.seek(0)
        code = None if killed.is_set() else proc.returncode
        return _Proc(code, out.read(), err.read(), usage.ru_utime + usage.ru_stime)


def run_experiment(exp: Experiment, out: Path, quick: bool) -> Outcome:
    """Run every seed of `exp` (sequentially) and reduce the runs to its figures."""
    command = (exp.quick_command or exp.command) if quick else exp.command
    seeds = (exp.quick_seeds or exp.seeds) if quick else exp.seeds
    runs: Runs = []
    stamp = machine_stamp()
    t0 = time.perf_counter()
    cpu = 0.0
    for seed in seeds:
        argv = _argv(command, seed, out / "runs" / exp.key / str(seed))
        proc = _run(argv, exp.timeout_s)
        cpu += proc.cpu_s
        error = ""
        if proc.returncode is None:
            error = f"seed {seed}: timed out after {exp.timeout_s:.0f} s"
        elif proc.returncode not in (0, 1) or not proc.stdout.strip():
            last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
            error = f"seed {seed}: exit {proc.returncode}: {last}"
        if error:
            wall = time.perf_counter() - t0
            return Outcome(exp, command, seeds, runs, error, wall, {}, stamp, cpu)
        runs.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    wall = time.perf_counter() - t0
    return Outcome(exp, command, seeds, runs, "", wall, reduce(exp, runs), stamp, cpu)


def reduce(exp: Experiment, runs: Runs) -> dict[str, Any]:
    """Each figure of `exp` from its runs (None, with a line on stderr, when a key is missing)."""
    values: dict[str, Any] = {}
    for fig in exp.figures:
        try:
            values[fig.label] = fig.value(runs)
        except (KeyError, IndexError, TypeError, ValueError) as exc:
            values[fig.label] = None
            print(f"report: {exp.key}: {fig.label}: {exc!r}", file=sys.stderr)
    return values


def load(exp: Experiment, out: Path) -> Outcome | None:
    """The outcome an earlier run wrote to `out/<key>.json`, its figures reduced again."""
    path = out / f"{exp.key}.json"
    if not path.exists():
        return None
    rec = json.loads(path.read_text())
    runs = rec["runs"]
    values = reduce(exp, runs) if not rec["error"] else {}
    command = rec["command"].removeprefix("pushpick ")
    seeds = tuple(rec["seeds"])
    cpu = rec.get("cpu_s") or 0.0  # a record without it (or null: not measured) reads as 0
    return Outcome(
        exp, command, seeds, runs, rec["error"], rec["wall_s"], values, rec["stamp"], cpu
    )


def run_all(
    experiments: Sequence[Experiment], out: Path, quick: bool, jobs: int, log: Callable[[str], None]
) -> list[Outcome]:
    """Run the experiments, `jobs` at a time, writing each one's JSON (`out/<key>.json`) as it
    ends."""
    out.mkdir(parents=True, exist_ok=True)

    def task(exp: Experiment) -> Outcome:
        res = run_experiment(exp, out, quick)
        state = f"failed ({res.error})" if res.error else "done"
        log(f"{exp.key}: {state} in {res.wall_s:.0f} s ({res.cpu_s:.0f} CPU s)")
        record = {
            "key": exp.key,
            "area": exp.area,
            "what": exp.what,
            "command": "pushpick " + res.command,
            "seeds": list(res.seeds),
            "error": res.error,
            "wall_s": res.wall_s,
            "cpu_s": res.cpu_s,
            "stamp": res.stamp,
            "figures": res.values,
            "runs": res.runs,
        }
        (out / f"{exp.key}.json").write_text(json.dumps(record, indent=1) + "\n")
        return res

    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        return list(pool.map(task, experiments))


# ---------------------------------------------------------------------- results.md
def machine_stamp() -> dict[str, Any]:
    """The commit, the date, the CPU count and the 1-minute load, as an experiment starts."""
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        commit += "+changes" if dirty else ""
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown"
    date = datetime.now(UTC).strftime("%Y-%m-%d")
    return {"commit": commit, "date": date, "cpus": os.cpu_count(), "load": os.getloadavg()[0]}


def header(outcomes: Sequence[Outcome], quick: bool) -> str:
    """One line: the commit(s), the date(s), the CPU count, the load, and which run this is."""
    stamps = [o.stamp for o in outcomes if o.stamp]
    if not stamps:
        return "no experiment run"

    def counted(key: str) -> str:
        seen: dict[str, int] = {}
        for st in stamps:
            seen[str(st[key])] = seen.get(str(st[key]), 0) + 1
        if len(seen) == 1:
            return next(iter(seen))
        return ", ".join(f"{k} ({n} experiments)" for k, n in seen.items())

    # a record written from a command's own --json output, not by this runner, has no load
    loads = [float(st["load"]) for st in stamps if st.get("load") is not None]
    unknown = len(stamps) - len(loads)
    span = f"{min(loads):.1f}–{max(loads):.1f}" if loads else "not recorded"
    if loads and unknown:
        span += f" ({unknown} experiments without a recorded load)"
    kind = "quick" if quick else "full"
    return (
        f"commit {counted('commit')} · {counted('date')} · {counted('cpus')} CPUs · "
        f"1-min load at the start {span} · {kind} run"
    )


def _seed_text(seeds: tuple[int, ...]) -> str:
    if len(seeds) <= 1:
        return ""
    if list(seeds) == list(range(seeds[0], seeds[-1] + 1)):
        return f", seeds {seeds[0]}–{seeds[-1]}"
    return ", seeds " + ",".join(str(s) for s in seeds)


def format_value(fig: Figure, value: Any) -> str:
    """The figure as text ("n/a" when it could not be computed)."""
    if value is None:
        return "n/a"
    if isinstance(value, Share):
        return f"{value.k} of {value.n}"
    if isinstance(value, float) and math.isinf(value) and value > 0:
        return "never"  # e.g. a recovery time when some run did not recover
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return fig.fmt.format(value * fig.scale if fig.scale != 1.0 else value)


def verdict(fig: Figure, value: Any) -> str:
    """met / missed / blank (no target)."""
    if fig.met is None:
        return ""
    if value is None:
        return "missed"
    return "met" if fig.met(value) else "missed"


def _cell(text: str) -> str:
    """A table cell: a '|' inside it (|y| in a label) must not end the cell."""
    return text.replace("|", "\\|")


def table_row(cells: Sequence[str]) -> str:
    """One markdown table row; a '|' inside a cell does not end it."""
    return "| " + " | ".join(_cell(c) for c in cells) + " |"


def render(outcomes: Sequence[Outcome], quick: bool, left_out: Sequence[str] = ()) -> str:
    """The whole results.md (`left_out`: the keys of the experiments a quick run leaves out)."""
    lines = ["# pushpick results", "", header(outcomes, quick), ""]
    lines.append("Generated by `pushpick report" + (" --quick" if quick else "") + "`; ")
    lines[-1] += "every row's command prints its figure (`--json`)."
    if left_out:
        lines[-1] += " Only the full run has " + ", ".join(f"`{k}`" for k in left_out) + "."
    areas: dict[str, list[Outcome]] = {}
    for o in outcomes:
        areas.setdefault(o.experiment.area, []).append(o)
    for area, group in areas.items():
        lines += ["", f"## {area}", "", "| what | command | figure | value | target | |"]
        lines.append("|---|---|---|---|---|---|")
        for o in group:
            cmd = "`pushpick " + _cell(o.command.format(seed="S", out="DIR")) + "`"
            cmd += _seed_text(o.seeds)
            if o.error:
                lines.append(
                    f"| {o.experiment.what} | {cmd} | — | {_cell('failed: ' + o.error)} | | |"
                )
                continue
            for i, fig in enumerate(o.experiment.figures):
                v = o.values.get(fig.label)
                what = o.experiment.what if i == 0 else ""
                shown_cmd = cmd if i == 0 else ""
                row = [
                    what,
                    shown_cmd,
                    fig.label,
                    format_value(fig, v),
                    fig.target,
                    verdict(fig, v),
                ]
                lines.append(table_row(row))
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------- the README's table
README_BEGIN = "<!-- figures: generated by `pushpick report --readme README.md` -->"
README_END = "<!-- /figures -->"


@dataclass(frozen=True)
class Headline:
    """One README row: figure `label` of experiment `key`, described as `what`."""

    key: str
    label: str
    what: str


def headline_table(
    headlines: Sequence[Headline], outcomes: dict[str, Outcome], experiments: Sequence[Experiment]
) -> tuple[str, list[str]]:
    """The README's figures table (what | measured | target | met) and the headlines it could
    not fill (their experiment has not run or failed)."""
    by_key = {e.key: e for e in experiments}
    lines = ["| what | measured | target | |", "|---|---|---|---|"]
    missing: list[str] = []
    for h in headlines:
        exp = by_key[h.key]
        fig = next(f for f in exp.figures if f.label == h.label)
        o = outcomes.get(h.key)
        if o is None or o.error:
            missing.append(f"{h.key}: {o.error if o else 'not run'}")
            continue
        v = o.values.get(h.label)
        lines.append(table_row([h.what, format_value(fig, v), fig.target or "—", verdict(fig, v)]))
    return "\n".join(lines), missing


def splice(text: str, begin: str, end: str, body: str) -> str:
    """`text` with what lies between the markers `begin` and `end` replaced by `body`."""
    if begin not in text or end not in text:
        raise ValueError(f"no {begin!r} … {end!r} markers")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    return f"{head}{begin}\n{body}\n{end}{tail}"


def splice_readme(text: str, table: str) -> str:
    """`text` with the table between the README's markers replaced by `table`."""
    return splice(text, README_BEGIN, README_END, table)


def doc_markers(name: str) -> tuple[str, str]:
    """The markers around the generated table `name` in a document of docs/."""
    return f"<!-- generated by `pushpick report --docs docs`: {name} -->", f"<!-- /{name} -->"
