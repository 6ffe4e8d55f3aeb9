"""Plant physics benchmark (issue 4): real-time factor and per-step time at 1 kHz.

    python bench/bench_plant.py [--seconds 20] [--json out.json]

Runs the twin alone (no sockets) with sea state 6 and the crane under a holding command,
pinned to one core if allowed. Same-run baseline: pybullet's bare stepSimulation of the
same multibody (what the physics costs without the twin's per-step work: ship targets,
fall-angle servo, rope, actuators).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
import pybullet as pb

sys.path.insert(0, os.path.dirname(__file__))
from _stats import pct  # noqa: E402

from plant_server.ship_motion import load_ship_motion  # noqa: E402
from plant_server.twin import CraneTwin  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated time")
    ap.add_argument("--json")
    a = ap.parse_args()
    try:
        os.sched_setaffinity(0, {0})
    except (AttributeError, OSError):
        pass
    tw = CraneTwin(ship=load_ship_motion("sea_state_6"), ideal_actuators=True)
    init = tw.crane["initial"]
    q = np.array([init["theta0"], init["d1"], init["d2"], init["d3"], 0.0, init["theta6"], init["theta7"]])
    dep = tw.dependent(q)
    q[4] = (init["l8"] + tw.geo.rope_length(dep["theta1"], dep["theta2"], q[3], dep["theta5"])) / tw.geo.r_w
    tw.reset(q)
    # a working crane: holding efforts from a first settle plus a weak PD at 100 Hz (as a
    # controller would command), so the open-loop-unstable crane stays in its strokes
    n = int(a.seconds / tw.dt)
    per = np.empty(n)
    clock = time.perf_counter_ns
    u0 = None
    t0 = time.perf_counter()
    for i in range(n):
        if i % 10 == 0:
            st = tw.state()
            if u0 is None:
                u0 = np.array([0.0, 4.0e5, 2.0e4, -1.9e4, -8.6e3])
            e, ed = st.q[:5] - q[:5], st.qd[:5]
            u = u0 + np.array([0.25 * (2e5 * e[0] + 1e5 * ed[0]), -4e6 * e[1] - 8e5 * ed[1], -4e5 * e[2] - 8e4 * ed[2],
                               -1e5 * e[3] - 4e4 * ed[3], -3e4 * e[4] - 1e4 * ed[4]])
            tw.command(u)
        s = clock()
        tw.step()
        per[i] = (clock() - s) / 1e3
    wall = time.perf_counter() - t0
    bare = np.empty(min(n, 5000))
    for i in range(bare.size):
        s = clock()
        pb.stepSimulation(physicsClientId=tw.client)
        bare[i] = (clock() - s) / 1e3
    res = {"sim_s": a.seconds, "wall_s": wall, "real_time_factor": a.seconds / wall,
           "max_loop_error_m": max(tw.loop_errors())}
    print(f"{a.seconds:.0f} s simulated at 1 kHz in {wall:.2f} s wall: real-time factor {res['real_time_factor']:.1f}x "
          f"(target >= 20x)")
    res["step_us"] = pct(per, "twin step (physics + twin work)")
    res["bare_step_us"] = pct(bare, "baseline: bare pybullet stepSimulation")
    print(f"  bare-physics ceiling: {1e3 / res['bare_step_us']['p50']:.1f}x real time")
    tw.close()
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=2)


if __name__ == "__main__":
    main()
