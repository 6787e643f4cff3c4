"""A fixed-rate reactive loop: the Panda dodges a thrown ball while it reaches its goal.

Run:  python examples/reactive_loop.py [--realtime]

The "robot" here is a simulated velocity-controlled arm (q += dq * dt); replace ``send`` with
your driver. With --realtime the loop sleeps to hold 100 Hz, as it would on a robot.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import apf3d
from apf3d.planning.reactive import ReactiveController, obstacles_at

RATE_HZ = 100.0


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--realtime", action="store_true", help="sleep to hold the rate")
    parser.add_argument("--scene", default=str(Path(__file__).parent.parent / "scenes" /
                                               "panda_thrown_ball.toml"))
    args = parser.parse_args()
    scene = apf3d.load_scene(args.scene)
    controller = ReactiveController(scene.robot, scene.goal, obstacles_at(scene.obstacles, 0.0),
                                    scene.planner, rate_hz=RATE_HZ)
    q, dt = scene.start.copy(), 1.0 / RATE_HZ
    next_tick = time.perf_counter()
    worst = np.inf
    for k in range(1000):
        t = k * dt
        dq = controller.step(q, obstacles_at(scene.obstacles, t))  # the obstacles as sensed now
        worst = min(worst, controller.last_clearance)
        q = np.clip(q + dq * dt, scene.robot.lower, scene.robot.upper)  # "send" to the robot
        if controller.reached(q):
            print(f"reached the goal at t = {t:.2f} s, minimum clearance {worst * 1e3:.1f} mm")
            return
        if args.realtime:
            next_tick += dt
            time.sleep(max(0.0, next_tick - time.perf_counter()))
    print(f"not reached after {1000 * dt:.0f} s, minimum clearance {worst * 1e3:.1f} mm")


if __name__ == "__main__":
    main()
