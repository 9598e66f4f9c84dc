"""`pushpick report`: reducers, the results table, and the README's figures against it."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

from server.cli.report import experiments
from server.report import Experiment, Figure, Share, le, render, run_all, share, worst

ROOT = Path(__file__).resolve().parents[1]
CELL = re.compile(r"(?<!\\)\|")  # a cell boundary, not an escaped \| inside a cell


def test_share_counts_and_is_judged_as_a_fraction() -> None:
    runs = [{"y": 0.001}, {"y": 0.004}, {"y": -0.002}]
    s = share(lambda r: abs(r["y"]) <= 0.003)(runs)
    assert s == Share(2, 3)
    assert le(0.5)(Share(1, 3)) and not le(0.5)(Share(2, 3))
    assert worst("y", absolute=True)(runs) == 0.004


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
    assert "exit 2" in outcomes[1].error
    md = render(outcomes, quick=False)
    assert re.search(
        r"\| a short MPC bench \| `pushpick bench mpc --steps 20 --json` \| median \| "
        r"\d+\.\d\d ms \| ≤ 1e9 ms \| met \|",
        md,
    )
    assert "failed: " in md and sys.executable not in md


def _readme_figures() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Figures", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in section.splitlines() if line.startswith("|") and "---" not in line]
    figures: list[str] = []
    for row in rows[1:]:  # the header row names columns
        cells = [c.strip() for c in CELL.split(row.strip("|"))]
        figures.append(cells[1])  # what | measured | target | met
    return figures


def test_every_figure_the_readme_quotes_is_in_the_generated_results() -> None:
    results = (ROOT / "docs" / "results" / "results.md").read_text()
    figures = _readme_figures()
    assert len(figures) >= 10
    cells = {c.strip() for line in results.splitlines() for c in CELL.split(line)}
    missing = [f for f in figures if f not in cells]
    assert not missing, f"README figures not in docs/results/results.md: {missing}"
