"""What the tracker node needs to start: its tracker from the parameters, or a clear error."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from remote_core.models.checkpoint import CheckpointError
from remote_core.perf.threads import auto_workers
from remote_core.pipeline import overlap_refusal
from remote_core.tracked_pose import check_pose
from remote_core.tracker import Tracker
from remote_core.tracker_options import load_tracker
from remote_ros.assets import MissingAssetError, default_checkpoint
from remote_ros.node_params import NodeSettings, resolve_device


class StartupError(Exception):
    """The node cannot start (bad parameter, missing or bad checkpoint): one line for the user."""


def load_node_tracker(
    settings: NodeSettings, start_pose: np.ndarray, info: Callable[[str], object]
) -> tuple[Tracker, Path, dict, int]:
    """The tracker of ``settings`` starting at camera pose ``start_pose`` (T_world_cam), its
    checkpoint path and metadata, and the keyframe pairs to keep in flight (``pair_workers``;
    0: `auto_workers`, 1 where the tracker cannot). ``info`` logs what was chosen; StartupError
    names a missing or bad checkpoint, a bad option, or pairs in flight the tracker cannot run.
    """
    try:
        path = Path(settings.checkpoint) if settings.checkpoint else default_checkpoint()
    except MissingAssetError as exc:
        raise StartupError(str(exc)) from None
    device = resolve_device(settings.device)
    workers = settings.pair_workers or auto_workers(device)
    threads: int | str = settings.torch_threads or "auto"
    if workers > 1 and not settings.torch_threads:
        threads = 1  # each pair in flight runs its engine on one thread: no start-up probe
    try:
        tracker, options, metadata = load_tracker(
            path,
            device=device,
            initial_pose=check_pose(start_pose, "initial pose"),
            override_label="parameter",
            precision=settings.precision,
            backend=settings.backend,
            threads=threads,
            frame_stride=settings.frame_stride,
            keyframe_motion_px=settings.keyframe_motion_px,
            keyframe_max_span=settings.keyframe_max_span,
            input_size=settings.input_size,
            crop=settings.crop,
            pairing_tolerance=settings.pairing_tolerance,
            fusion=settings.fusion,
            frame_period_ns=settings.frame_period_ns,
            dark_level=settings.dark_level,
            bright_level=settings.bright_level,
            min_contrast=settings.min_contrast,
        )
    except (CheckpointError, ValueError) as exc:
        raise StartupError(str(exc)) from None
    refusal = overlap_refusal(tracker)
    if refusal is not None and settings.pair_workers > 1:
        raise StartupError(
            f"pair_workers {settings.pair_workers} {refusal} (set pair_workers to 1 or 0)"
        )
    workers = workers if refusal is None else 1
    if settings.pair_delay and workers > 1:
        tracker.model = DelayedHeads(tracker.model, settings.pair_delay)  # type: ignore[assignment]
    info(
        f"tracker options: {options.describe()}; running on {tracker.backend} "
        f"({tracker.precision}), {tracker.threads} CPU threads, {workers} pair(s) in flight"
    )
    return tracker, path, metadata, workers


class DelayedHeads:
    """The ``pair_delay`` test hook: ``net`` whose pose head first waits ``delay_s`` seconds
    on the worker thread running it; everything else is ``net``'s."""

    def __init__(self, net: Any, delay_s: float) -> None:
        self.net, self.delay_s = net, delay_s

    def pair_head(self, prev: Any, cur: Any, prev_cache: Any, cur_cache: Any) -> Any:
        time.sleep(self.delay_s)
        return self.net.pair_head(prev, cur, prev_cache, cur_cache)

    def __getattr__(self, name: str) -> Any:
        """``net``'s attribute; its ``pair_head_detailed`` (where it has one) delayed too."""
        attribute = getattr(self.net, name)
        if name != "pair_head_detailed":
            return attribute

        def delayed(*args: Any) -> Any:
            time.sleep(self.delay_s)
            return attribute(*args)

        return delayed
