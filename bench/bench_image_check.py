"""What the label-free image check costs per pair (docs/benchmarks.md).

    python bench/bench_image_check.py [--size 128] [--pairs 40] [--repeats 5]

Renders a randomised nasal sequence at the network input size, then times, per k = 4 pair of
network inputs, the grey conversion of both frames, the sparse Lucas-Kanade tracks there and
back (`remote_core.image_motion.track_points`) and the epipolar ratio under the true motion
(`remote_core.consistency.image_check_ratio`); OpenCV on one thread, as the tracker's worker
runs it beside the network. Prints the median and p90 wall milliseconds of each part and the
median number of tracked points.
"""

from __future__ import annotations

import argparse
import sys
import time

import cv2
import numpy as np

from remote_core.consistency import image_check_ratio
from remote_core.geometry import relative_pose
from remote_core.image_motion import to_grey, track_points
from remote_core.sim import randomised_config
from remote_core.sim.simulation import Simulation


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=128, help="network input side, pixels")
    parser.add_argument("--pairs", type=int, default=40)
    parser.add_argument("--repeats", type=int, default=5, help="timed runs of each pair")
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    size = (args.size, args.size)
    sim = Simulation(randomised_config("nasal", 7990, 4 * args.pairs + 1, size))
    inputs = [sim.frame(i).rgb.astype(np.float32).transpose(2, 0, 1) / 255.0
              for i in range(0, 4 * args.pairs + 1, 4)]  # fmt: skip
    grey_ms, track_ms, ratio_ms, points = [], [], [], []
    for p in range(args.pairs):
        truth = relative_pose(sim.poses[4 * p], sim.poses[4 * p + 4])
        valid = inputs[p].mean(axis=0) > 0.02
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            a, b = to_grey(inputs[p]), to_grey(inputs[p + 1])
            t1 = time.perf_counter()
            tracks = track_points(a, b, valid)
            t2 = time.perf_counter()
            image_check_ratio(tracks, truth, sim.K)
            t3 = time.perf_counter()
            grey_ms.append(1e3 * (t1 - t0))
            track_ms.append(1e3 * (t2 - t1))
            ratio_ms.append(1e3 * (t3 - t2))
        points.append(len(tracks.start))
    total = np.add(np.add(grey_ms, track_ms), ratio_ms)
    parts = (("grey", grey_ms), ("tracks", track_ms), ("ratio", ratio_ms), ("per pair", total))
    for name, values in parts:
        median, p90 = np.median(values), np.percentile(values, 90)
        print(f"{name:12s} median {median:6.2f} ms  p90 {p90:6.2f} ms")
    print(f"{args.size}x{args.size}, {args.pairs} pairs x {args.repeats}, "
          f"median {np.median(points):.0f} points")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
