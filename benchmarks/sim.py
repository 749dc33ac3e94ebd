"""Rendering and simulation speed of `innon.sim` (CPU Mesa EGL unless a GPU GL is present).

    MUJOCO_GL=egl .venv/bin/python benchmarks/sim.py [--frames 10] [--official ../shared/robots]

Measured in the same run, each as seconds per frame and as a ratio to the 30 Hz frame budget
(1/30 s; a ratio below 1 is faster than real time):
- the human head view (tabletop + hand capsules) at 240x320,
- the built-in robot's head camera (`MujocoRobot.get_images`) at 240x320,
- `MujocoRobot.step()` (one 30 Hz control tick = 16 physics steps),
- the side-by-side retargeting figure at 640x360 (built-in robot; with --official, G1 + H1 + GR1,
  with and without shadows).
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

BUDGET = 1.0 / 30.0


def timed(fn, n: int) -> float:
    fn()  # warm-up (GL context, texture upload)
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n


def report(name: str, s: float) -> None:
    print(f"{name:<44} {s * 1e3:9.1f} ms/frame   {s / BUDGET:7.2f} x the 30 Hz budget")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--official", default=None, help="folder of the official robot descriptions")
    a = ap.parse_args()

    from innon.robots import load_robot
    from innon.sim import SceneConfig, build_human_scene, build_scene, render_human, render_trajectories
    from innon.sim.interface import MujocoRobot
    from innon.space.example import example_tracking
    from innon.space.state import to_episode_world

    tr = example_tracking(a.frames)
    _, head_W, lm_W, _ = to_episode_world(tr.head, tr.landmarks)
    scene = build_human_scene()
    t = time.perf_counter()
    render_human(scene, head_W, lm_W)
    report("human head view 240x320", (time.perf_counter() - t) / a.frames)

    robot = load_robot("innon_humanoid")
    with MujocoRobot(robot) as sim:
        report("robot head camera 240x320", timed(sim.get_images, a.frames))
        report("MujocoRobot.step (16 physics steps)", timed(sim.step, 30 * a.frames))

    def figure(robots, label, shadows=True):
        sc = build_scene(robots, SceneConfig(offscreen=(640, 360), shadows=shadows))
        qs = {r.name: np.repeat(r.nominal_q[None], a.frames, 0) for r in robots}
        t = time.perf_counter()
        render_trajectories(sc, qs, 640, 360)
        report(label, (time.perf_counter() - t) / a.frames)

    figure([robot], "figure 640x360, innon_humanoid")
    if a.official:
        names = ("g1_inspire", "h1_inspire", "gr1t1_fourier")
        official = [load_robot(n, assets=a.official) for n in names]
        figure(official, "figure 640x360, G1 + H1 + GR1-T1")
        figure(official, "  same, no shadows", shadows=False)


if __name__ == "__main__":
    main()
