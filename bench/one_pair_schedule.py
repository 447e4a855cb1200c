"""Why a node that runs one pair at a time falls below 1 / (pair time): a replay on a simulated
clock of the node's hand-off (newest frame wins the slot) through the real Tracker.

    source install/setup.bash && python bench/one_pair_schedule.py [--fps 30] [--stride 4]
        [--pair-ms 138 277 ...] [--seconds 60]

Frames arrive every 1 / fps seconds. The worker, when free, takes the newest frame that arrived
(older ones were dropped from the slot) and pushes it through `remote_core.tracker.Tracker`
(a small random REMOTE net; the pose values do not matter, only the states); a push that ran the
network (TRACKING) keeps the worker busy for ``--pair-ms``, anything else (a frame between
keyframes, a re-anchor) for no time. Prints, per pair time, the poses per second against the
1 / (pair time) a busy loop would give and against the stream's keyframe rate, and how many
keyframes were re-anchored (taken more than stride + tolerance periods after their anchor, so
no pose). No wall-clock timing: the figures follow from the stamps and the pair time alone.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from remote_core.models import build_model, get_config
from remote_core.tracked_pose import TrackState
from remote_core.tracker import Tracker


def replay(fps: float, stride: int, pair_s: float, seconds: float) -> dict[str, float]:
    """Poses/s, re-anchors and idle share of one-pair-at-a-time tracking (module doc)."""
    torch.manual_seed(0)
    model = build_model(get_config("remote", input_size=(32, 32))).eval()
    tracker = Tracker(model, frame_stride=stride, precision="fp32")
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (32, 32, 3), dtype=np.uint8) for _ in range(8)]
    period = 1.0 / fps
    count = int(seconds * fps)
    now, taken, busy = 0.0, -1, 0.0
    states: dict[TrackState, int] = dict.fromkeys(TrackState, 0)
    while True:
        newest = min(count - 1, int(now / period + 1e-9))
        if newest <= taken:  # nothing new: wait for the next frame
            if taken >= count - 1:
                break
            now = (taken + 1) * period
            continue
        taken = newest
        stamp_ns = round(1e9 + taken * period * 1e9)
        answer = tracker.push(frames[taken % len(frames)], stamp_ns)
        if answer is not None:
            states[answer.state] += 1
            if answer.state is TrackState.TRACKING:
                now += pair_s
                busy += pair_s
    poses = states[TrackState.TRACKING]
    return {
        "pair_ms": round(1e3 * pair_s, 1),
        "poses_per_s": round(poses / seconds, 3),
        "busy_loop_per_s": round(1.0 / pair_s, 3),
        "keyframes_per_s_asked": round(fps / stride, 3),
        "reanchored": states[TrackState.REANCHORED],
        "network_busy_share": round(busy / now, 3) if now else 0.0,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--stride", type=int, default=4)
    parser.add_argument("--pair-ms", type=float, nargs="+", default=[100.0, 138.0, 180.0, 277.0])
    parser.add_argument("--seconds", type=float, default=60.0)
    options = parser.parse_args()
    torch.set_num_threads(1)
    for pair_ms in options.pair_ms:
        row = replay(options.fps, options.stride, pair_ms / 1e3, options.seconds)
        print(
            f"pair {row['pair_ms']} ms: {row['poses_per_s']:.2f} poses/s, "
            f"{row['poses_per_s'] / row['busy_loop_per_s']:.2f} of the busy loop's "
            f"{row['busy_loop_per_s']:.2f} (the stream asks {row['keyframes_per_s_asked']:.2f}); "
            f"{row['reanchored']} keyframes re-anchored; network busy "
            f"{100 * row['network_busy_share']:.0f}% of the time"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
