"""The meso verify beyond the planner's own model: scaled boxes and independent integration."""

from __future__ import annotations

import json

import numpy as np
import pytest

from control_worker.meso.mechanics import Probe, Wall, simulate
from control_worker.meso.params import MesoParams
from server.cli import main
from sim.meso_experiments import run_many
from sim.meso_plant import (
    CompliantContact,
    MesoWorld,
    draw_world,
    execute,
    scale_bounds,
    simulate_compliant,
)


def test_scale_one_is_the_certified_box_and_the_same_worlds(robust_plan):
    box = scale_bounds(robust_plan.bounds, 1.0, robust_plan.params.mu)
    assert box == robust_plan.bounds
    assert run_many(robust_plan, 6, 4, 4.0, 1, bounds=box) == run_many(robust_plan, 6, 4, 4.0, 1)


def test_scaled_box_draws_outside_the_certified_one(robust_plan):
    b = robust_plan.bounds
    box = scale_bounds(b, 2.0, robust_plan.params.mu)
    assert box.sense_pos == pytest.approx(2 * b.sense_pos)
    assert (box.mu_lo, box.mu_hi) == pytest.approx((0.18, 0.42))
    rng = np.random.default_rng(0)
    worlds = [draw_world(rng, robust_plan.params, box, 2) for _ in range(40)]
    assert max(abs(w.sense_err[0]) for w in worlds) > b.sense_pos
    assert min(w.params.mu for w in worlds) < b.mu_lo


def test_fine_step_agrees_with_the_planner_stepper_on_the_nominal_world(robust_plan):
    n = len(robust_plan.steps)
    world = MesoWorld(robust_plan.params, (0.0, 0.0, 0.0), ((0.0, 0.0),) * n, ((0.0, 0.0),) * n)
    rigid = execute(robust_plan, world)
    fine = execute(robust_plan, world, integrator="fine_step")
    assert rigid.success and fine.success, (rigid.reason, fine.reason)
    assert np.abs(np.array(fine.final[:2]) - rigid.final[:2]).max() < 3.0
    assert abs(fine.final[2] - rigid.final[2]) < 1e-3


@pytest.mark.parametrize("tips_y", [(-300.0,), (-300.0, 300.0)])
def test_compliant_contact_matches_the_rigid_lcp_in_the_stiff_limit(tips_y):
    # one tip below the centre (sticking, the part turns) and two tips (pure translation)
    p = MesoParams()
    probes = tuple(
        Probe((p.part.hx + 2.0, y), (-140.0, 0.0), p.mu, f"t{i}") for i, y in enumerate(tips_y)
    )
    q0 = np.zeros(3)
    rigid = simulate(q0, probes, 5.0, p, step_um=1.0, tol_um=0.0)
    soft = simulate_compliant(q0, probes, 5.0, p)
    assert rigid.success and soft.success
    assert np.abs(soft.q_final[:2] - rigid.q_final[:2]).max() < 0.5  # µm, of ~700 µm travel
    assert abs(soft.q_final[2] - rigid.q_final[2]) < 2e-3
    # a softer contact sinks deeper and leaves the part visibly behind: the law is really used
    softer = simulate_compliant(q0, probes, 5.0, p, law=CompliantContact(k=2.0e3))
    assert softer.q_final[0] - rigid.q_final[0] > 5.0


def test_compliant_wall_contact_is_a_collision():
    p = MesoParams()
    wall = Wall((-p.part.hx - 20.0, -2000.0), (-p.part.hx - 20.0, 2000.0), (1.0, 0.0))
    probes = (Probe((p.part.hx + 2.0, 0.0), (-140.0, 0.0), p.mu, "t"),)
    # the tip travels 30 µm: 2 to reach the part, 20 to bring it to the wall, 8 squeezing it
    tr = simulate_compliant(np.zeros(3), probes, 30.0 / 140.0, p, walls=(wall,))
    assert tr.wall_force > 0.0
    # springs in series, the tip's k against the wall's two vertices (2k): the wall sinks 8/3 µm
    assert tr.q_final[0] == pytest.approx(-20.0 - 8.0 / 3.0, abs=0.3)
    free = simulate_compliant(np.zeros(3), probes, 30.0 / 140.0, p)
    assert free.wall_force == 0.0 and free.q_final[0] < -27.0


def test_verify_json_has_the_scaled_and_independent_sections(tmp_path, capsys):
    argv = ["meso", "verify", "--trials", "2", "--workers", "1", "--trials-scaled", "2"]
    argv += ["--box-scales", "1.5,2", "--trials-independent", "2", "--json", "--out", str(tmp_path)]
    assert main(argv) == 0
    res = json.loads(capsys.readouterr().out)
    assert set(res["scaled"]) == {"1.5", "2"}
    for e in res["scaled"].values():
        assert e["trials"] == 2 and 0.0 <= e["success_rate"] <= 1.0
    assert set(res["independent"]) == {"rigid", "fine_step", "compliant"}
    for k in ("fine_step", "compliant"):
        e = res["independent"][k]
        assert e["trials"] == 2 and 0.0 <= e["same_outcome_as_rigid"] <= 1.0
        assert e["max_final_position_diff_um"] >= 0.0
    assert json.loads((tmp_path / "metrics.json").read_text())["scaled"] == res["scaled"]


@pytest.mark.parametrize(
    "value, words",
    [("x", "--box-scales: not a number: 'x'"), ("0.5", "each must lie in [1, 10]")],
)
def test_bad_box_scales_exit_2_one_line(value, words, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["meso", "verify", "--box-scales", value, "--out", str(tmp_path)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert words in err and len(err.strip().splitlines()) == 1, err
