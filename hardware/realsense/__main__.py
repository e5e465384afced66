"""``python -m hardware.realsense --check [--serial S]``: the manual check on a real D415.

Exit 0 when the camera streams as asked, 3 with one line on a hardware fault, 2 on bad input.
"""

from __future__ import annotations

import argparse
import sys

from hardware.errors import DriverUnavailable, HardwareFault

# A D415's full-resolution mode, the one the app streams (REFERENCE.md: 1280x720 at 30 fps).
D415_WIDTH, D415_HEIGHT, D415_FPS = 1280, 720, 30
WARMUP_FRAMES = 30  # 1 s at 30 fps for auto-exposure
FRAME_TIMEOUT_S = 5.0  # generous: a first frame after start can take a few seconds


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hardware.realsense", description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true", required=True, help="list devices, stream, print what they report")
    p.add_argument("--serial", default="", help="the camera to open (default: the only one connected)")
    p.add_argument("--width", type=int, default=D415_WIDTH, help="colour width, px")
    p.add_argument("--height", type=int, default=D415_HEIGHT, help="colour height, px")
    p.add_argument("--depth-width", type=int, default=D415_WIDTH, help="depth width, px (848 or 1280 on a D415)")
    p.add_argument("--depth-height", type=int, default=D415_HEIGHT, help="depth height, px (480 or 720)")
    p.add_argument("--fps", type=int, default=D415_FPS)
    p.add_argument("--frames", type=int, default=30, help="frames to grab")
    args = p.parse_args(argv)
    from hardware.realsense.check import CheckRequest, run_check

    try:
        run_check(CheckRequest(serial=args.serial, width=args.width, height=args.height, depth_width=args.depth_width,
                               depth_height=args.depth_height, fps=args.fps, warmup_frames=WARMUP_FRAMES,
                               frames=max(2, args.frames), timeout_s=FRAME_TIMEOUT_S, depth_min=0.0,
                               depth_max=20.0))
    except (DriverUnavailable, ValueError) as e:
        print(f"realsense check: {e}", file=sys.stderr)
        return 2
    except HardwareFault as e:
        print(f"realsense check: {e}", file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":
    sys.exit(main())
