"""`innon demo`: the main job, offline, on the built-in example and the built-in robot."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from innon.cli import arg, command


@command("demo")
@dataclass(frozen=True)
class Demo:
    """Run innon end to end offline on CPU and write the results to OUT.

    1. the built-in human sequence in the unified space (saved and plotted);
    2. a mixed human + robot (innon_humanoid) dataset rendered in MuJoCo, written as LeRobot v3;
    3. the tiny Human0 trained with and without the embodiment discriminator (recipe `demo`);
    4. both probed for the embodiment (held-out accuracy, confusion matrix, probability box plot);
    5. one predicted action chunk retargeted to the robot and rendered.
    Prints the table (final loss, discriminator accuracy, probe accuracy); OUT/summary.md has it all.
    """

    out: Path = arg(Path("demo_out"), help="output folder")
    frames: int = arg(90, help="length of the built-in sequence (frames at 30 Hz)", min=1)
    human_episodes: int = arg(8, help="rendered human episodes", min=1)
    robot_episodes: int = arg(8, help="rendered robot episodes", min=1)
    episode_frames: int = arg(30, help="frames per rendered episode", min=1)
    steps: int = arg(0, help="training steps per model (0: the demo recipe's)", min=0)
    batch_size: int = arg(0, help="global batch (0: the demo recipe's)", min=0)
    space_only: bool = arg(False, help="only step 1 (the unified space), seconds")
    progress: bool = arg(True, help="progress bars")

    def run(self) -> int:
        from innon.space import layout
        from innon.space.commands import format_layout_table

        from .space_demo import plot_sequence, write_example

        print("innon: the unified human-centric state-action space (v1)")
        print(format_layout_table(layout.describe()))
        npz = write_example(self.out, self.frames)
        print(f"wrote the built-in human sequence ({self.frames} frames at 30 Hz): {npz}")
        png = plot_sequence(npz, self.out / "example_human.png")
        print(f"saved a plot of its frames: {png}")
        if self.space_only:
            return 0
        from .data import DemoDataConfig
        from .pipeline import DemoConfig, run_demo

        cfg = DemoConfig(
            data=DemoDataConfig(self.human_episodes, self.robot_episodes, self.episode_frames),
            steps=self.steps,
            batch_size=self.batch_size,
            progress=self.progress,
        )
        s = run_demo(self.out, cfg)
        print()
        print(s["table"])
        print()
        for r in s["runs"]:
            print(f"{r['name']}: {r['probe_pngs']['confusion']}  {r['probe_pngs']['probabilities']}")
        print(f"both models' probe probabilities: {s['probe_probabilities_both']}")
        c = s["chunk"]
        print(
            f"predicted chunk ({c['chunk_steps']} steps) retargeted to innon_humanoid: {c['mp4']}, {c['png']} "
            f"(wrist position error vs recorded: {c['wrist_position_error_m'] * 100:.1f} cm)"
        )
        t = s["timings"]
        print(
            "timings: "
            + ", ".join(f"{k.removesuffix('_s')} {v:.0f} s" for k, v in t.items())
            + f"; summary: {self.out / 'summary.md'}"
        )
        return 0
