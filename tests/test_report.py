"""`pushpick report`: reducers, the results table, and the README's figures against it."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from server.cli.report import HEADLINE, experiments, splice_doc_tables
from server.report import (
    README_BEGIN,
    README_END,
    Experiment,
    Figure,
    Outcome,
    Share,
    format_value,
    header,
    headline_table,
    le,
    load,
    render,
    run_all,
    share,
    splice_readme,
    worst,
)

ROOT = Path(__file__).resolve().parents[1]


def test_share_counts_and_is_judged_as_a_fraction() -> None:
    runs = [{"y": 0.001}, {"y": 0.004}, {"y": -0.002}]
    s = share(lambda r: abs(r["y"]) <= 0.003)(runs)
    assert s == Share(2, 3)
    assert le(0.5)(Share(1, 3)) and not le(0.5)(Share(2, 3))
    assert worst("y", absolute=True)(runs) == 0.004


def test_a_recovery_that_never_came_reads_never_and_misses_its_target() -> None:
    fig = Figure("slowest recovery", lambda runs: 0.0, "{:.2f} s", "≤ 5 s", le(5.0))
    assert format_value(fig, float("inf")) == "never"
    assert format_value(fig, 4.5) == "4.50 s"
    assert fig.met is not None
    assert not fig.met(float("inf"))


def test_every_experiment_key_is_unique_and_every_command_asks_for_json() -> None:
    exps = experiments()
    keys = [e.key for e in exps]
    assert len(keys) == len(set(keys))
    for e in exps:
        assert "--json" in e.command, e.key
        assert "--json" in (e.quick_command or e.command), e.key
        assert e.figures, e.key


def test_a_run_writes_its_json_and_a_row_per_figure(tmp_path: Path) -> None:
    exp = Experiment(
        key="bench-mpc-tiny",
        area="Speed",
        what="a short MPC bench",
        command="bench mpc --steps 20 --json",
        figures=(
            Figure("median", lambda runs: runs[0]["step_ms_p50"], "{:.2f} ms", "≤ 1e9 ms", le(1e9)),
        ),
    )
    failing = Experiment(
        key="bad",
        area="Speed",
        what="a command that does not exist",
        command="bench nothing --json",
        figures=(Figure("x", lambda runs: 0, "{}"),),
    )
    outcomes = run_all([exp, failing], tmp_path, quick=False, jobs=2, log=lambda _: None)
    record = json.loads((tmp_path / "bench-mpc-tiny.json").read_text())
    assert record["error"] == "" and record["runs"][0]["steps"] == 20
    # the child's own CPU time (importing numpy alone costs more than 10 ms)
    assert record["cpu_s"] > 0.01
    assert "exit 2" in outcomes[1].error
    md = render(outcomes, quick=False)
    assert re.search(
        r"\| a short MPC bench \| `pushpick bench mpc --steps 20 --json` \| median \| "
        r"\d+\.\d\d ms \| ≤ 1e9 ms \| met \|",
        md,
    )
    assert "failed: " in md and sys.executable not in md


def test_a_run_past_its_timeout_is_killed_and_reported(tmp_path: Path) -> None:
    slow = Experiment(
        key="slow",
        area="Speed",
        what="an MPC bench far longer than its timeout",
        command="bench mpc --steps 10000000 --json",
        figures=(Figure("x", lambda runs: 0, "{}"),),
        timeout_s=1.0,
    )
    (res,) = run_all([slow], tmp_path, quick=False, jobs=1, log=lambda _: None)
    assert res.error == "seed 0: timed out after 1 s" and res.runs == []


def test_the_push_rows_draw_no_figures(tmp_path: Path) -> None:
    pushes = [e for e in experiments() if e.command.startswith(("sim push ", "sim push-targets "))]
    assert len(pushes) > 20
    for e in pushes:
        assert "--no-figures" in e.command and "--no-figures" in (e.quick_command or e.command), (
            e.key
        )
    r = subprocess.run(
        [sys.executable, "-m", "server.cli", "sim", "push-targets", "--n", "1"]
        + ["--feedback", "noisy-truth", "--no-figures", "--out", str(tmp_path), "--json"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["n"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json"]


def test_the_quick_run_leaves_out_the_full_only_rows_and_says_so(tmp_path: Path) -> None:
    left_out = [e.key for e in experiments() if not e.in_quick]
    assert "ablation-mujoco-d---0" in left_out and "push-proposed-mujoco-ident-on" not in left_out
    r = subprocess.run(
        [sys.executable, "-m", "server.cli", "report", "--quick", "--only", "ablation-mujoco-d"]
        + ["--out", str(tmp_path)],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert r.returncode == 0, r.stderr
    assert not (tmp_path / "ablation-mujoco-d---0.json").exists()  # not run
    assert "Only the full run has `ablation-mujoco-d---0`." in (tmp_path / "results.md").read_text()


def test_every_headline_names_a_figure_of_an_experiment() -> None:
    figures = {(e.key, f.label) for e in experiments() for f in e.figures}
    missing = [h for h in HEADLINE if (h.key, h.label) not in figures]
    assert not missing, missing


def test_the_readme_table_is_the_one_generated_from_the_results() -> None:
    readme = (ROOT / "README.md").read_text()
    exps = experiments()
    out = ROOT / "docs" / "results"
    outcomes = {e.key: o for e in exps if (o := load(e, out)) is not None}
    table, _ = headline_table(HEADLINE, outcomes, exps)
    assert splice_readme(readme, table) == readme, (
        "run `pushpick report --render-only --readme README.md`"
    )
    assert len(table.splitlines()) >= 12  # the header, its rule and ten figures at the least


def test_the_docs_tables_are_the_ones_generated_from_the_results() -> None:
    out = ROOT / "docs" / "results"
    outcomes = {e.key: o for e in experiments() if (o := load(e, out)) is not None}
    texts = splice_doc_tables(ROOT / "docs", outcomes)
    assert {p.name for p in texts} == {"control.md", "perception.md", "pick.md"}
    stale = [p.name for p, text in texts.items() if text != p.read_text()]
    assert not stale, f"{stale}: run `pushpick report --render-only --docs docs`"
    assert re.search(r"\| MuJoCo \| `proposed` \| \d of 5;", texts[ROOT / "docs" / "control.md"])
    # the perception bench's table names the stream's frame size and gives every step
    bench = texts[ROOT / "docs" / "perception.md"]
    assert re.search(
        r"\| slider tracking update, \d+ × \d+ frame of the cell's stream \| [\d.]+ ms", bench
    )


def test_splice_replaces_only_between_the_markers_and_refuses_a_readme_without_them(
    tmp_path: Path,
) -> None:
    text = f"intro\n{README_BEGIN}\nold\n{README_END}\nrest\n"
    assert splice_readme(text, "| new |") == f"intro\n{README_BEGIN}\n| new |\n{README_END}\nrest\n"
    with pytest.raises(ValueError, match="markers"):
        splice_readme("no markers here", "| new |")
    bare = tmp_path / "README.md"
    bare.write_text("no markers\n")
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "server.cli",
            "report",
            "--render-only",
            "--out",
            str(tmp_path),
            "--readme",
            str(bare),
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert r.returncode == 2 and r.stderr.count("\n") == 1, (r.returncode, r.stderr)
    assert bare.read_text() == "no markers\n"


def test_docs_without_a_table_s_markers_are_refused_before_anything_runs(tmp_path: Path) -> None:
    for name in ("control.md", "pick.md"):
        (tmp_path / name).write_text("no markers\n")
    r = subprocess.run(
        [sys.executable, "-m", "server.cli", "report", "--render-only", "--out", str(tmp_path)]
        + ["--docs", str(tmp_path)],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert r.stderr.count("\n") == 1 and "--docs" in r.stderr, r.stderr
    assert not (tmp_path / "results.md").exists()  # refused before rendering anything
    assert (tmp_path / "control.md").read_text() == "no markers\n"


def test_the_header_gives_the_load_only_of_records_that_have_one() -> None:
    exp = Experiment(key="k", area="Speed", what="w", command="bench mpc --json", figures=())
    stamps = [
        {"commit": "abc1234", "date": "2026-12-17", "cpus": 2, "load": 1.25},
        {"commit": "abc1234", "date": "2026-12-17", "cpus": 2, "load": 3.5},
        {"commit": "def5678", "date": "2026-12-17", "cpus": 2, "load": None},
    ]
    line = header([Outcome(exp, exp.command, (0,), [], stamp=st) for st in stamps], quick=False)
    assert "1-min load at the start 1.2–3.5 (1 experiments without a recorded load)" in line
