"""How long a tracker on ONNX Runtime takes to build, anew and from the build cache.

    source install/setup.bash && python bench/onnx_build_time.py [--checkpoint CKPT]
        [--precision int8] [--input-size H W]

Runs `load_tracker` (backend onnxruntime, one thread) twice, each in a fresh Python process so
that imports count as they do for a starting node, with ``REMOTE_ROS_CACHE`` set to a new
temporary folder: the first run exports, calibrates and checks the accuracy and keeps the build
(`remote_core.perf.onnx_cache`), the second reads it back. Prints the CPU and both wall times.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

from remote_core.perf.cpu import cpu_info

BUILD = """
import sys
from remote_core.tracker_options import load_tracker
size = tuple(int(v) for v in sys.argv[3:5]) or None
tracker = load_tracker(sys.argv[1], backend="onnxruntime", precision=sys.argv[2], threads=1,
                       input_size=size).tracker
print(tracker.model.from_cache)
"""


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default="remote_ros/data/remote_sim.pt")
    parser.add_argument("--precision", default="int8", choices=("int8", "fp32", "auto"))
    parser.add_argument("--input-size", type=int, nargs=2, metavar=("H", "W"))
    options = parser.parse_args()
    cpu = cpu_info()
    print(f"CPU: {cpu.model} (flags {' '.join(cpu.flags)}); load {os.getloadavg()}")
    size = [str(v) for v in options.input_size or []]
    with tempfile.TemporaryDirectory(prefix="remote_build_cache_") as cache:
        env = os.environ | {"REMOTE_ROS_CACHE": cache}
        for label in ("anew", "from the cache"):
            started = time.perf_counter()
            done = subprocess.run(
                [sys.executable, "-c", BUILD, options.checkpoint, options.precision, *size],
                env=env, capture_output=True, text=True, check=True,
            )  # fmt: skip
            seconds = time.perf_counter() - started
            print(f"build {label}: {seconds:.1f} s (from the cache: {done.stdout.strip()})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
