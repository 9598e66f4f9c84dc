"""Write tests/data/mpc_osqp_pins.json from the OSQP formulation of the MPC (run at the commit
that still solves the uncondensed OSQP problems; the OSQP problems are solved to 1e-10 and
polished, so the pins are the problems' solutions, not a tolerance's approximation).

    PYTHONPATH=$PWD python tests/record_mpc_pins.py
"""

from __future__ import annotations

import json
import subprocess

import osqp

from control_worker.push.mpc import FamilyMPC
from tests.test_mpc_pins import P0, PINS, build, cases, closed_loop_states, solve_case

TIGHT = {"eps_abs": 1e-10, "eps_rel": 1e-10, "polishing": True, "max_iter": 200000}


def tighten(mpc: FamilyMPC) -> FamilyMPC:
    for qp in mpc.qps:
        qp.solver.update_settings(**TIGHT)
    return mpc


def record(sol) -> dict:
    return {
        "u": sol.u.tolist(),
        "mode": sol.mode,
        "costs": list(sol.costs),
        "feasible": [c is not None for c in sol.costs],
        "statuses": list(sol.statuses),
        "predicted_dx": None if sol.predicted_dx is None else sol.predicted_dx.tolist(),
    }


def main() -> None:
    out: dict = {
        "recorded_by": "tests/record_mpc_pins.py",
        "commit": subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip(),
        "solver": f"OSQP {osqp.__version__} (uncondensed, mm-scaled), {TIGHT}",
        "cases": {},
    }
    for case in cases():
        mpc, p = build(case)
        out["cases"][case["name"]] = record(solve_case(tighten(mpc), p, case))
    states = closed_loop_states()
    mpc = tighten(FamilyMPC(P0))
    out["sequence"] = {"states": states, "solutions": [record(mpc.solve(s)) for s in states]}
    PINS.parent.mkdir(exist_ok=True)
    PINS.write_text(json.dumps(out, indent=1) + "\n")
    for name, c in out["cases"].items():
        print(f"{name:22s} {c['mode']!s:5s} {c['feasible']} {c['statuses']}")
    print("sequence modes", [s["mode"] for s in out["sequence"]["solutions"]])


if __name__ == "__main__":
    main()
