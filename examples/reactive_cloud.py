"""A reactive loop among sensed points: the Panda reaches its goal while a ball, seen only as a
point cloud refreshed at 30 Hz, flies through the workspace.

Run:  python examples/reactive_cloud.py [--realtime] [--speed 1.0]

The "camera" is simulated: every sensor period (1/30 s) it samples the ball's surface at its
current position (:func:`apf3d.geometry.surface.sphere_surface`, a point every 1 cm) and hands
the controller a new ``Obstacle.point_cloud`` of the same name; the controller runs at 100 Hz and
reuses the last cloud between sensor updates (so the cloud lags the ball by up to one sensor
period). The clearance printed is measured against the TRUE ball at every control step, exactly:
coal's distance between the ball and every link's collision mesh. The "robot" is a simulated
velocity-controlled arm (q += dq * dt); replace ``send`` with your driver. With --realtime the
loop sleeps to hold 100 Hz, as it would on a robot.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

import apf3d
from apf3d.geometry.surface import sphere_surface

RATE_HZ = 100.0  #: control rate
SENSOR_HZ = 30.0  #: camera rate
START = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
GOAL = np.array([0.9, 0.3, 0.2, -1.8, 0.0, 2.0, 0.785])
BALL_RADIUS = 0.07  #: m
BALL_START = np.array([0.35, 0.9, 0.45])  #: m, on the robot's left
BALL_DIRECTION = np.array([0.0, -1.0, 0.0])  #: towards its right, across the arm's path
SPACING = 0.01  #: m between sampled points on the ball


@dataclass(frozen=True)
class Run:
    """What one run of the loop measured."""

    reached: bool
    time_to_goal: float  #: s (inf when not reached)
    min_clearance: float  #: m, exact, against the true ball, over every control step
    sensor_frames: int  #: clouds handed to the controller
    control_steps: int


def ball_centre(t: float, speed: float) -> np.ndarray:
    """Where the true ball is at time ``t`` (s)."""
    return BALL_START + speed * t * BALL_DIRECTION


def sense(t: float, speed: float) -> apf3d.Obstacle:
    """The camera's cloud of the ball at ``t``: points on its surface, in the world."""
    points = sphere_surface(BALL_RADIUS, SPACING) + ball_centre(t, speed)
    return apf3d.Obstacle.point_cloud(points, name="camera")


class TrueClearance:
    """Exact distance (m) from the robot's collision meshes to the true ball (coal)."""

    def __init__(self, robot: apf3d.Robot) -> None:
        self.robot = robot
        self.data = robot.model.createData()
        self.gdata = pin.GeometryData(robot.collision_model)
        self.ball = coal.Sphere(BALL_RADIUS)

    def __call__(self, q: np.ndarray, centre: np.ndarray) -> float:
        """The smallest link-to-ball distance at ``q`` (negative: penetration)."""
        pin.forwardKinematics(self.robot.model, self.data, q)
        pin.updateGeometryPlacements(self.robot.model, self.data, self.robot.collision_model,
                                     self.gdata)
        ball_pose = coal.Transform3s(np.eye(3), np.asarray(centre, dtype=float))
        best = math.inf
        for k, obj in enumerate(self.robot.collision_model.geometryObjects):
            pose = self.gdata.oMg[k]
            result = coal.DistanceResult()
            coal.distance(obj.geometry, coal.Transform3s(pose.rotation, pose.translation),
                          self.ball, ball_pose, coal.DistanceRequest(), result)
            best = min(best, result.min_distance)
        return best


def run(speed: float = 1.0, realtime: bool = False, duration: float = 10.0) -> Run:
    """The 100 Hz loop with a 30 Hz cloud; see the module docstring."""
    robot = apf3d.Robot.from_example("panda")
    cloud = sense(0.0, speed)
    controller = apf3d.ReactiveController(robot, GOAL, [cloud], rate_hz=RATE_HZ)
    clearance = TrueClearance(robot)
    q, dt = START.copy(), 1.0 / RATE_HZ
    frame, frames, worst = 0, 1, math.inf
    next_tick = time.perf_counter()
    for k in range(int(round(duration * RATE_HZ))):
        t = k * dt
        now = math.floor(t * SENSOR_HZ + 1e-9)
        if now != frame:  # a new camera frame: a new cloud (else the last one is reused)
            frame, frames = now, frames + 1
            cloud = sense(now / SENSOR_HZ, speed)
        dq = controller.step(q, [cloud])
        q = np.clip(q + dq * dt, robot.lower, robot.upper)  # "send" to the robot
        worst = min(worst, clearance(q, ball_centre(t + dt, speed)))
        if controller.reached(q):
            return Run(True, t + dt, worst, frames, k + 1)
        if realtime:
            next_tick += dt
            time.sleep(max(0.0, next_tick - time.perf_counter()))
    return Run(False, math.inf, worst, frames, int(round(duration * RATE_HZ)))


def main(argv: Sequence[str] | None = None) -> Run:
    """Parse the arguments, run the loop, print what it measured."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--realtime", action="store_true", help="sleep to hold the rate")
    parser.add_argument("--speed", type=float, default=1.0, help="ball speed (m/s)")
    args = parser.parse_args(argv)
    result = run(args.speed, args.realtime)
    where = f"reached the goal at t = {result.time_to_goal:.2f} s" if result.reached else \
        "not reached"
    print(f"{where}, minimum clearance to the true ball {result.min_clearance * 1e3:.1f} mm "
          f"({result.sensor_frames} clouds at {SENSOR_HZ:.0f} Hz, {result.control_steps} steps "
          f"at {RATE_HZ:.0f} Hz)")
    return result


if __name__ == "__main__":
    main()
