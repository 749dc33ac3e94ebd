"""A screenshot of the Rerun viewer showing a recording at one frame, without a display.

Spawns a headless Rerun viewer (`innon.datasets.viewer.HeadlessViewer`: needs a Vulkan driver,
on a CPU-only machine Mesa's lavapipe, `apt-get install mesa-vulkan-drivers`), opens the .rrd with
the layout it carries, moves the time cursor and saves what the viewer paints. Prints the views'
warnings and errors, if any. The figures in docs/VIEWER.md were made with it:

    python scripts/viewer_screenshot.py episode.rrd docs/images/rerun_episode.png --frame 45
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rrd", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--frame", type=int, default=0, help="frame index to show")
    ap.add_argument("--settle", type=float, default=3.0, help="seconds to let the software renderer paint")
    a = ap.parse_args(argv)
    from innon.datasets.viewer import HeadlessViewer

    with HeadlessViewer(a.rrd) as v:
        v.at(a.frame, a.settle)
        png = v.screenshot(a.out)
        for name, reports in v.reports().items():
            for r in reports:
                print(f"view {name}: {r.severity}: {r.summary}", file=sys.stderr)
    print(f"wrote {png} (frame {a.frame})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
