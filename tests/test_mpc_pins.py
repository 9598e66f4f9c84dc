"""The MPC's decisions pinned against the OSQP formulation it replaced.

``tests/data/mpc_osqp_pins.json`` holds, for each case below, what the uncondensed OSQP
problems of ``control_worker/push/mpc.py`` decided when solved to 1e-10 (polished, so the
problems' solutions rather than a tolerance's approximation): the command u, the winning
mode, the three family costs J, which families were feasible, and the winner's predicted δx.
The recorder and the OSQP code are in the commit the file names
(``git show 149e1c1:tests/record_mpc_pins.py``); ``params`` are the MPC's parameters then.
The condensed QPs must make the same decisions: u within 1e-5 m/s, costs within 1e-5, same
mode, same feasibility.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from control_worker.push.mpc import FamilyMPC
from control_worker.push.params import PushControlParams
from control_worker.push.pusher_slider import PusherSlider

PINS = Path(__file__).parent / "data" / "mpc_osqp_pins.json"
# the controller parameters the pins were recorded with (the defaults at the recording
# commit; a later change of a default does not move the pins)
P0 = replace(
    PushControlParams(),
    **{
        k: tuple(v) if isinstance(v, list) else v
        for k, v in json.loads(PINS.read_text())["params"].items()
    },
)


def _ref(kind: str, H: int, p: PushControlParams) -> np.ndarray | None:
    """ẋ*_n over the horizon: the straight line (None), a rotation, an arc, a stop."""
    un = p.u_nom[0]
    if kind == "line":
        return None
    if kind == "rotation":  # the seed's rotation in place at α
        return np.tile([0.0, 0.0, p.alpha, 0.0], (H, 1))
    if kind == "arc":  # path following on a 60 mm arc
        return np.tile([un, 0.0, un / 0.06, 0.0], (H, 1))
    if kind == "stop":  # the segment ends inside the horizon
        r = np.tile([un, 0.0, 0.0, 0.0], (H, 1))
        r[H // 2 :] = 0.0
        return r
    if kind == "line_then_rotation":
        r = np.tile([un, 0.0, 0.0, 0.0], (H, 1))
        r[H // 3 :] = [0.0, 0.0, -p.alpha, 0.0]
        return r
    raise ValueError(kind)


def cases() -> list[dict[str, Any]]:
    """Single solves from a fresh controller: (params overrides, model, prev mode, δx_0,
    reference, py_shift)."""
    out: list[dict[str, Any]] = []

    def add(name: str, dx0, ref="line", params=None, model=None, prev=None, shift=0.0):
        out.append(
            {
                "name": name,
                "params": params or {},
                "model": model,  # None or {"mu_p": …, "c_scale": …}: set_model after the build
                "prev_mode": prev,
                "dx0": [float(v) for v in dx0],
                "ref": ref,
                "py_shift": shift,
            }
        )

    add("zero", [0, 0, 0, 0])
    add("lateral", [0.0, 0.004, 0.0, 0.0])
    add("heading", [0.0, 0.0, 0.05, 0.0])
    add("mixed", [-0.002, 0.004, 0.03, 0.01])
    add("mixed_neg", [0.001, -0.003, -0.05, -0.015])
    add("behind", [-0.01, 0.0, 0.0, 0.002])
    add("shove", [0.0, 0.02, 0.1, 0.005])
    add("py_near_bound", [0.0, 0.002, 0.01, 0.029])
    add("py_near_bound_neg", [0.0, -0.001, -0.02, -0.0302])
    add("py_beyond_bound", [0.0, 0.001, 0.0, 0.034])  # the p_y bound relaxed to the state
    add("py_shift", [0.0, 0.002, 0.01, 0.004], shift=0.003)
    add("py_shift_near_bound", [0.0, -0.002, 0.0, -0.028], shift=-0.002)
    add("rotation", [0.0, 0.0, -0.1, 0.01], ref="rotation")
    add("rotation_py", [0.001, 0.001, 0.05, 0.02], ref="rotation")
    add("arc", [0.0, 0.002, 0.02, -0.01], ref="arc")
    add("stop", [0.002, -0.001, 0.01, 0.003], ref="stop")
    add("line_then_rotation", [0.0, 0.001, 0.0, -0.012], ref="line_then_rotation")
    add("prev_SL", [0.0, 0.002, 0.02, 0.004], prev="SL")
    add("prev_SR", [0.0, 0.002, 0.02, 0.004], prev="SR")
    add("prev_SR_away", [0.0, 0.002, 0.02, -0.004], prev="SR")
    add("table4_WH", [-0.002, 0.004, 0.03, 0.01], params={"riccati_terminal": False})
    add("short_H", [0.001, -0.003, -0.05, -0.015], params={"H": 6, "H_m": 2})
    add("H35", [0.0, 0.003, 0.02, 0.006], params={"H": 35, "H_m": 5})
    add("model_c_mu", [-0.002, 0.004, 0.03, 0.01], model={"mu_p": 0.15, "c_scale": 1.3})
    add("model_c_low", [0.0, -0.003, 0.04, 0.012], model={"mu_p": 0.3, "c_scale": 0.7})
    add("model_rot", [0.0, 0.0, -0.1, 0.01], ref="rotation", model={"mu_p": 0.12, "c_scale": 1.6})
    # families infeasible: a lateral velocity the cone cannot give (sliding needs |u_t| large)
    tight = {"u_t_min": -0.0004, "u_t_max": 0.0004}
    add("sliding_infeasible", [0.0, 0.004, 0.03, 0.01], params=tight)
    add(
        "all_infeasible",
        [0, 0, 0, 0],
        params={
            "H": 5,
            "H_m": 1,
            "u_n_max": 0.002,
            "u_nom": (0.0015, 0.0),
            "u_t_min": 0.01,
            "u_t_max": 0.02,
            "cone_margin": 0.05,
        },
    )
    return out


def closed_loop_states(n: int = 60) -> list[list[float]]:
    """A closed loop's δx_0 sequence (the states are replayed, so the pin does not depend on
    integrating through the solver's own differences): a push from an offset contact."""
    p = P0
    mpc, m = FamilyMPC(p), p.model()
    x = np.array([0.0, 0.004, 0.05, 0.015])
    states = []
    for k in range(n):
        dx = np.array([x[0] - p.u_nom[0] * k * p.Ts, x[1], x[2], x[3]])
        states.append([float(v) for v in dx])
        sol = mpc.solve(dx)
        x = m.integrate(x, sol.u, p.Ts, 10)
    return states


def build(case: dict[str, Any]) -> tuple[FamilyMPC, PushControlParams]:
    """The controller of a case, its model set in place when the case has one."""
    params = dict(case["params"])
    if "u_nom" in params:
        params["u_nom"] = tuple(params["u_nom"])
    p = replace(P0, **params)
    mpc = FamilyMPC(p)
    if case["model"] is not None:
        base = p.model()
        mpc.set_model(
            PusherSlider(p.a, p.b, case["model"]["mu_p"], c=case["model"]["c_scale"] * base.c)
        )
    mpc.prev_mode = case["prev_mode"]
    return mpc, p


def solve_case(mpc: FamilyMPC, p: PushControlParams, case: dict[str, Any]):
    return mpc.solve(np.array(case["dx0"]), _ref(case["ref"], p.H, p), case["py_shift"])


def _pins() -> dict[str, Any]:
    return json.loads(PINS.read_text())


def _check(sol, pin: dict[str, Any], where: str) -> None:
    feasible = [c is not None for c in sol.costs]
    assert feasible == pin["feasible"], where
    assert sol.mode == pin["mode"], where
    np.testing.assert_allclose(sol.u, pin["u"], atol=1e-5, rtol=0, err_msg=where)
    for j, (c, c_pin) in enumerate(zip(sol.costs, pin["costs"], strict=True)):
        if c_pin is not None:
            assert c is not None and abs(c - c_pin) <= 1e-5, (where, j, c, c_pin)
    if pin["predicted_dx"] is None:
        assert sol.predicted_dx is None, where
    else:
        np.testing.assert_allclose(sol.predicted_dx, pin["predicted_dx"], atol=1e-6, err_msg=where)


@pytest.mark.parametrize("case", cases(), ids=lambda c: c["name"])
def test_single_solve_agrees_with_osqp(case):
    pin = _pins()["cases"][case["name"]]
    mpc, p = build(case)
    _check(solve_case(mpc, p, case), pin, case["name"])


def test_the_pins_cover_infeasible_families_and_every_winning_mode():
    pins = _pins()["cases"]
    assert any(not all(c["feasible"]) and any(c["feasible"]) for c in pins.values())
    assert any(not any(c["feasible"]) for c in pins.values())
    assert {c["mode"] for c in pins.values()} == {"ST", "SL", "SR", None}


def test_a_closed_loop_sequence_agrees_with_osqp():
    """Successive solves of one controller (warm starts, Algorithm 1's previous mode)."""
    pins = _pins()["sequence"]
    mpc = FamilyMPC(P0)
    for k, (dx, pin) in enumerate(zip(pins["states"], pins["solutions"], strict=True)):
        _check(mpc.solve(np.array(dx)), pin, f"step {k}")
    assert len({s["mode"] for s in pins["solutions"]}) >= 2  # the sequence switches


def test_set_model_in_place_agrees_with_osqp_after_several_models():
    """set_model twice (identified, then back): the same decisions as the pinned fresh ones."""
    pins = _pins()["cases"]
    case = next(c for c in cases() if c["name"] == "model_c_mu")
    mpc, p = build(case)
    mpc.set_model(PusherSlider(p.a, p.b, 0.3, c=0.7 * p.model().c))
    mpc.set_model(PusherSlider(p.a, p.b, 0.15, c=1.3 * p.model().c))
    _check(solve_case(mpc, p, case), pins["model_c_mu"], "model_c_mu after two set_model")
    mpc.set_model(p.model())
    base = next(c for c in cases() if c["name"] == "mixed")
    _check(solve_case(mpc, p, base), pins["mixed"], "mixed after set_model back")


def test_cases_are_distinct():
    names = [c["name"] for c in cases()]
    assert len(names) == len(set(names))
    assert all(math.isfinite(v) for c in cases() for v in c["dx0"])


def test_one_controller_through_every_case_agrees_with_osqp():
    """One controller solving the default-parameter cases back to back, twice: each solve
    starts from the previous one's active sets and cached reference terms (other states,
    other references, families infeasible in between), and must still decide as pinned."""
    pins = _pins()["cases"]
    same = [c for c in cases() if not c["params"] and c["model"] is None]
    assert any(not all(pins[c["name"]]["feasible"]) for c in same)
    assert len({c["ref"] for c in same}) >= 4
    mpc = FamilyMPC(P0)
    for case in same + same[::-1]:
        mpc.prev_mode = case["prev_mode"]
        _check(solve_case(mpc, P0, case), pins[case["name"]], case["name"])
