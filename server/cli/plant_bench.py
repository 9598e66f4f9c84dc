"""``pushpick bench plant``: how fast each pusher–slider plant runs against real time.

A plant is timed inside the closed loop of a ``sim push`` (the ``proposed`` controller,
noisy-truth feedback, the realistic conditions of ``sim.push_experiments``), so it steps
through contact, sticking and sliding as in the experiments: the plant's own time
(``apply`` + ``step``) and the whole loop's (plant + controller), wall and CPU, per simulated
second. The real-time factor is simulated seconds per wall second (≥ 1: faster than real time),
and per CPU second (what the plant costs when the machine is shared).
The camera and tracker are not in it: they cost the same on either plant (``bench perception``).
"""

from __future__ import annotations

import argparse
from typing import Any

from server.cli._common import CliError, Groups, emit_json, progress

PLANTS = ("model", "mujoco")


def register(groups: Groups) -> None:
    """Add ``bench plant``."""
    b = groups.command(
        "bench",
        "plant",
        "time the pusher-slider plants (model and MuJoCo) inside a closed-loop 'proposed' push "
        "against real time: s of wall and CPU time per simulated second and the real-time "
        "factor, medians over repeats; writes nothing",
        _bench_plant,
    )
    b.add_argument(
        "--plant",
        choices=(*PLANTS, "both"),
        default="both",
        help="which plant to time (default both)",
    )
    b.add_argument(
        "--seconds", type=float, default=10.0, help="simulated seconds per repeat (default 10)"
    )
    b.add_argument("--repeat", type=int, default=5, help="repeats per plant (default 5)")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--json", action="store_true", help="print one JSON object (default: also)")


def _bench_plant(args: argparse.Namespace) -> int:
    import numpy as np

    if not 1.0 <= args.seconds <= 600.0:
        raise CliError("--seconds must be in [1, 600]")
    if not 1 <= args.repeat <= 100:
        raise CliError("--repeat must be in 1..100")
    plants = PLANTS if args.plant == "both" else (args.plant,)
    out: dict[str, Any] = {}
    for plant in plants:
        runs = [
            time_plant(plant, args.seconds, args.seed + r)
            for r in progress(range(args.repeat), f"bench plant {plant}", total=args.repeat)
        ]
        med = {k: float(np.median([r[k] for r in runs])) for k in runs[0]}
        out[plant] = {
            **med,
            "realtime_factor_p50": 1.0 / med["plant_wall_s_per_sim_s"],
            "realtime_factor_cpu_p50": 1.0 / med["plant_cpu_s_per_sim_s"],
            "loop_realtime_factor_p50": 1.0 / med["loop_wall_s_per_sim_s"],
        }
    out["simulated_s_per_repeat"] = args.seconds
    out["repeats"] = args.repeat
    out["note"] = (
        "medians over repeats of a closed-loop 'proposed' push (noisy-truth feedback); plant_* = "
        "the plant's apply + step, loop_* = plant + controller; realtime_factor = simulated s ÷ "
        "wall s of the plant alone (_cpu: ÷ its CPU s, which preemption by other processes does "
        "not inflate), loop_realtime_factor = of the loop"
    )
    emit_json(out)
    return 0


def time_plant(plant: str, seconds: float, seed: int) -> dict[str, float]:
    """Wall and CPU seconds per simulated second of one closed-loop push on ``plant``."""
    import time

    from control_worker.push.control import PushController
    from control_worker.push.params import PushControlParams
    from sim.push_experiments import Conditions, make_plant

    p = PushControlParams()
    cond = Conditions(plant=plant)
    pl = make_plant(p, cond, cond.x0, seed)
    ctl = PushController(p)
    steps = int(round(seconds / p.Ts))
    x = pl.measure()
    ctl.reset(x, [(steps * p.Ts * p.u_nom[0] * 1.5 + 0.05, 0.0)], 0.0)  # never finishes
    plant_wall = plant_cpu = loop_wall = loop_cpu = 0.0
    t_sim = 0.0
    for k in range(steps):
        w0, c0 = time.perf_counter(), time.process_time()
        s = ctl.step(x, k * p.Ts)
        w1, c1 = time.perf_counter(), time.process_time()
        pl.apply(s.v_WP)
        pl.step()
        x = pl.measure()
        w2, c2 = time.perf_counter(), time.process_time()
        plant_wall += w2 - w1
        plant_cpu += c2 - c1
        loop_wall += w2 - w0
        loop_cpu += c2 - c0
        t_sim += p.Ts
        if s.done or pl.failed:
            break
    return {
        "plant_wall_s_per_sim_s": plant_wall / t_sim,
        "plant_cpu_s_per_sim_s": plant_cpu / t_sim,
        "loop_wall_s_per_sim_s": loop_wall / t_sim,
        "loop_cpu_s_per_sim_s": loop_cpu / t_sim,
    }
