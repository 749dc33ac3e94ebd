"""`innon demo`: the main job, offline, on the built-in example."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from innon.cli import arg, command


@command("demo")
@dataclass(frozen=True)
class Demo:
    """Run innon's main job offline on the built-in example and write the results to OUT."""

    out: Path = arg(Path("demo_out"), help="output folder")
    frames: int = arg(90, help="length of the built-in sequence (frames at 30 Hz)")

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
        return 0
