"""The online tracker: video frames in, absolute camera poses out (no ROS).

One `Tracker` is shared by the ROS node (``remote_ros.tracker_node``), ``remote evaluate``, the
bag tools, ``remote bench`` and validation during training (all build it through
`remote_core.tracker_options`), so they turn the same frames and stamps into the same poses.

What it does with each frame (``Tracker.push(rgb, stamp_ns)``):

1. Pairing by time, not by arrival count. The tracker keeps one *anchor*: the last good frame
   whose pose it knows. With stride ``k`` and nominal frame period ``T`` (a fixed value, or the
   median of recent stamp differences), a frame's *span* is ``(stamp - anchor_stamp) / T``
   periods. A span is *within the pairing window* when, rounded to whole periods, it is at most
   ``k + tolerance`` (rounded, so that stamp jitter cannot push a frame one period late out of
   a window of tolerance 1).
   - span < ``k - min(tolerance, 0.5)``: a frame between keyframes. ``push`` returns ``None`` and
     the frame is not even preprocessed (the paper's protocol: poses for frames k, 2k, ...).
   - span from ``k - min(tolerance, 0.5)`` on and within the window: the next keyframe. The net
     predicts the relative pose anchor -> frame, the absolute pose is chained (``T_frame =
     T_anchor @ T_rel``), the frame becomes the anchor: state ``TRACKING``.
   - span beyond the window: a gap (the keyframe was lost). The motion over the gap cannot be
     estimated, so the pose is held and the frame becomes the new anchor: ``REANCHORED``.
   Because the early side never reaches past half a period, frame k-1 is never taken for frame k;
   a tolerance above 0.5 lets a late frame (k+1, ...) stand in for a dropped keyframe.
   With ``keyframe_motion_px`` (`remote_core.keyframes`) the stride is the earliest keyframe: a
   frame from span k on is the next keyframe once the measured image motion from the anchor
   reaches that many pixels, or at span ``keyframe_max_span`` (which then takes k's place in the
   window); until then ``push`` returns ``None`` for it too.
2. Bad frames are skipped without losing the anchor. A frame fails the frame check
   (`remote_core.frames.FrameCheck`) when it is black, saturated or uniform (lens covered, a
   specular flash, blood or an instrument on the lens), or has a shape no camera gives (a side under
   16 px, an aspect ratio above 8); a keyframe fails too when the network's output for it is not
   finite. Such a frame never touches the trajectory: the pose is held and the anchor kept
   (``REJECTED``, with the reason), so the next good frame pairs with that anchor while its span is
   within the window, and only re-anchors (``gap``) beyond it. One black frame in every seven costs
   each affected keyframe one frame of delay, not a pair. Only when a frame fails while the anchor
   is already out of reach (its span beyond the window, or no anchor left) is tracking ``LOST``: the
   anchor is dropped, and the next good frame re-anchors at the held pose (``REANCHORED``,
   ``recovered``). Frames that fail before the first good one are ``REJECTED`` too; the first good
   frame then gets the initial pose.
3. A stamp not later than the previous frame's is ignored (``OUT_OF_ORDER``). A stamp that jumps
   far (more than `PERIOD_JUMP_PERIODS` periods and 1 s) ahead of or behind the previous frame's
   is ignored too (``OUT_OF_ORDER``) unless the next frame confirms the jump
   (`remote_core.stamps`); that frame then re-anchors on the new time line with the pose held
   (``REANCHORED``). So one hostile stamp far in the future costs one frame, and a camera clock
   that was set or a bag that was restarted costs two.
4. A change of frame size is confirmed the same way: a frame whose size differs from the
   anchor's is skipped (``REJECTED``, ``size_change``) unless the next frame has that size too;
   that one re-anchors at the held pose (``REANCHORED``, ``size_change``). One frame of another
   size in a stream costs that frame; a camera that really switched resolution costs two.

Poses are 4x4 float64 ``T_world_cam`` (metres, camera optical frame: z forward, x right, y down);
the first good frame gets the initial pose. Not thread-safe, except `Tracker.observe_stamp`.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from remote_core.consistency import (
    CheckHistory,
    composition_disagreement,
    default_intrinsics,
    image_check_ratio,
    scale_intrinsics,
)
from remote_core.covariance_calibration import CovarianceCalibration
from remote_core.frames import (
    CropSpec,
    FrameCheck,
    check_frame,
    parse_crop,
    prepare_frame,
    resolve_crop,
)
from remote_core.fusion import (
    FusedMotion,
    MotionFilter,
    network_variance,
)
from remote_core.geometry import vec_to_pose
from remote_core.image_motion import SparseTracks, to_grey, track_points
from remote_core.keyframes import KeyframeRule
from remote_core.motion_prior import MotionPrior, motion_to_pose, pose_to_motion
from remote_core.pair_error import PairError
from remote_core.perf.inference import prepare_for_inference
from remote_core.pose_covariance import PoseCovariance
from remote_core.stamps import (
    PERIOD_JUMP_PERIODS,
    FramePeriodEstimator,
    StampTimeline,
    StampVerdict,
    jump_limit_ns,
)
from remote_core.tracked_pose import TrackedPose, TrackState, check_pose

if TYPE_CHECKING:
    from remote_core.perf.inference import TrackerNetwork


@dataclass
class _Anchor:
    """The last frame with a known pose: what the next keyframe is paired with."""

    stamp_ns: int
    native_shape: tuple[int, int]
    tensor: torch.Tensor
    cache: Any = field(default=None)
    tracks: SparseTracks | None = field(default=None, repr=False)
    """The sparse tracks from the anchor it pairs with, when the keyframe rule measured them."""
    _grey: NDArray[np.uint8] | None = field(default=None, repr=False)

    def grey(self) -> NDArray[np.uint8]:
        """The network input as [H, W] uint8 grey (made once), for the sparse tracks."""
        if self._grey is None:
            self._grey = to_grey(self.tensor.detach().to("cpu").numpy())
        return self._grey


class Tracker:
    """Frames in, absolute camera poses out, with a REMOTE ``PoseNet``.

    Args:
        model: a PoseNet (``remote_core.models``): ``forward(prev, cur)`` and
            ``predict_pair(prev, cur, prev_cache)`` on RGB [1, 3, H, W] float in [0, 1].
        frame_stride: k, the keyframe spacing in frame periods (the paper: 4); with
            ``keyframe_motion_px`` the earliest keyframe (`remote_core.keyframes`).
        input_size: network input ``(height, width)`` as in ``RemoteConfig.input_size``;
            None: the model config's.
        crop: ``(x, y, width, height)`` cut from each native frame before resizing, or
            ``"center"`` (the centred square of each frame, `resolve_crop`); None: whole.
        initial_pose: T_world_cam [4, 4] of the first frame (and after each reset); None: identity.
        device: torch device for the network ("cpu", "cuda", "cuda:1", ...).
        pairing_tolerance: how far (in frame periods) a keyframe's span may be from k; see the
            module docstring. 1.0 bridges one dropped keyframe.
        frame_period_ns: the nominal frame period; None: estimated from the stamps seen.
        reuse_features: pair with ``predict_pair`` reusing the anchor's cached features (same
            poses as the uncached ``forward``, one feature pass less per pair).
        frame_check: what makes a frame unusable (`FrameCheck`; such frames are skipped).
        precision: "auto" (bf16 where the device has native bf16, else fp32), "fp32" (the
            reference path) or "bf16": see ``remote_core.perf.inference``; ``self.precision``
            is the resolved one. bf16 runs a converted copy of ``model``.
        fusion: chain the pair motion fused with the motion prior (`remote_core.fusion`); False
            chains the network's own (the paper's raw numbers).
        image_check: run the label-free image check on each pair (sparse tracks between the
            two network inputs, `remote_core.image_motion`; every backend).
        consistency_interval: every n-th pair also predicts the double pair for the
            self-consistency check (one pair head more per n pairs); 0: never.
        motion_prior: the checkpoint's training motion prior (the filter's anchor); None: zero.
        pair_error: the checkpoint's measured per-pair network error (the least variance the
            filter gives the network, `remote_core.pair_error`); None: none known.
        covariance_calibration: the checkpoint's calibration of the fused covariance (its
            variance scale and the pair errors' correlation time,
            `remote_core.covariance_calibration`); None: the filter's variance, pairs taken as
            independent. Used with ``fusion`` only (it was fitted on the fused chain).
        intrinsics: K [3, 3] of the native frames, for the image check; None: a 90 degree
            horizontal field of view at the network input (`set_intrinsics` changes it).
        keyframe_motion_px: median image motion (pixels at the network input) from which a
            frame at or after ``frame_stride`` is the next keyframe; 0: the fixed stride.
        keyframe_max_span: with ``keyframe_motion_px``, the latest keyframe (frame periods).
    """

    threads: int
    """CPU threads the network runs on; set by `TrackerOptions.build`, which chose them."""
    backend: str
    """What runs the network ("torch", "onnxruntime"); set by `TrackerOptions.build`."""

    def __init__(
        self,
        model: TrackerNetwork,
        *,
        frame_stride: int = 4,
        input_size: tuple[int, int] | None = None,
        crop: CropSpec | None = None,
        initial_pose: ArrayLike | None = None,
        device: str | torch.device = "cpu",
        pairing_tolerance: float = 1.0,
        frame_period_ns: int | None = None,
        reuse_features: bool = True,
        frame_check: FrameCheck | None = None,
        precision: str = "auto",
        fusion: bool = True,
        image_check: bool = True,
        consistency_interval: int = 8,
        motion_prior: MotionPrior | None = None,
        pair_error: PairError | None = None,
        covariance_calibration: CovarianceCalibration | None = None,
        intrinsics: ArrayLike | None = None,
        keyframe_motion_px: float = 0.0,
        keyframe_max_span: int = 16,
    ) -> None:
        if consistency_interval < 0:
            raise ValueError(f"consistency_interval must be >= 0, got {consistency_interval}")
        self.keyframe_rule = KeyframeRule(
            int(frame_stride), float(keyframe_motion_px), int(keyframe_max_span)
        )
        if pairing_tolerance < 0:
            raise ValueError(f"pairing_tolerance must be >= 0, got {pairing_tolerance}")
        if frame_period_ns is not None and frame_period_ns <= 0:
            raise ValueError(f"frame_period_ns must be positive, got {frame_period_ns}")
        size = input_size if input_size is not None else _config_input_size(model)
        if len(size) != 2 or min(size) < 1:
            raise ValueError(f"input_size must be (height, width) >= 1, got {size}")
        self.device = torch.device(device)
        self.model, self.precision = prepare_for_inference(model, precision, self.device)
        self.frame_stride = int(frame_stride)
        self.input_size = (int(size[0]), int(size[1]))
        try:
            self.crop = parse_crop(crop)
        except ValueError as exc:
            raise ValueError(f"crop: {exc}") from None
        self.pairing_tolerance = float(pairing_tolerance)
        # The smallest span (frame periods) that makes a frame a keyframe candidate, and the
        # largest span at which a frame still pairs with the anchor.
        self._keyframe_span = self.frame_stride - min(self.pairing_tolerance, 0.5)
        self._pairing_window = self.keyframe_rule.latest_span + self.pairing_tolerance
        self.reuse_features = reuse_features
        self.frame_check = frame_check or FrameCheck()
        self._fixed_period_ns = frame_period_ns
        self._periods = FramePeriodEstimator()
        self._initial_pose = (
            np.eye(4) if initial_pose is None else check_pose(initial_pose, "initial_pose")
        )
        self.fusion = bool(fusion)
        self.image_check = bool(image_check)
        self.consistency_interval = int(consistency_interval)
        calibration = covariance_calibration if self.fusion else None
        self.covariance_calibration = calibration
        """The calibration the published covariance carries (None: the filter's own)."""
        self.motion_filter = MotionFilter(
            motion_prior,
            self.frame_stride,
            pair_error=pair_error,
            variance_scale=None if calibration is None else calibration.scale,
        )
        self.checks = CheckHistory()
        self._native_K = None if intrinsics is None else np.array(intrinsics, dtype=np.float64)
        self._input_K: dict[tuple[int, int], NDArray[np.float64]] = {}
        self.reset()

    @property
    def pose(self) -> NDArray[np.float64]:
        """The current T_world_cam [4, 4] (a copy): the anchor's pose, or the held pose."""
        return self._pose.copy()

    @property
    def initial_pose(self) -> NDArray[np.float64]:
        """The pose the first frame gets after start or reset (a copy)."""
        return self._initial_pose.copy()

    @property
    def frame_period_ns(self) -> int | None:
        """The nominal frame period in use (fixed or estimated), or None before it is known."""
        return self._fixed_period_ns or self._periods.period_ns

    @property
    def anchor_stamp_ns(self) -> int | None:
        """The stamp of the frame the next keyframe pairs with, or None without an anchor."""
        return None if self._anchor is None else self._anchor.stamp_ns

    def observe_stamp(self, stamp_ns: int) -> None:
        """Feed a frame stamp to the period estimate without the frame (thread-safe).

        A node that drops frames before ``push`` feeds every received stamp here so the period
        reflects the camera, not the node's processing rate.
        """
        self._periods.observe(int(stamp_ns))

    def reset(self, initial_pose: ArrayLike | None = None) -> None:
        """Start over: no anchor, the pose back to the initial pose (replaced when given)."""
        if initial_pose is not None:
            self._initial_pose = check_pose(initial_pose, "initial_pose")
        self._pose = self._initial_pose.copy()
        self._anchor: _Anchor | None = None
        self._started = False
        self._timeline = StampTimeline()
        self._held_shape: tuple[int, int] | None = None
        self._chain_length = 0
        self._periods.restart()
        self.motion_filter.reset()
        self.checks.clear()
        self._covariance: PoseCovariance | None = None
        self._before_anchor: tuple[_Anchor, NDArray[np.float64]] | None = None
        """The anchor before the current one and the network's relative pose from it to the
        current anchor (for the self-consistency check)."""
        self.last_input: torch.Tensor | None = None

    def set_intrinsics(self, K: ArrayLike | None) -> None:
        """K [3, 3] of the native frames for the image check (None: the 90 degree default),
        e.g. from camera_info."""
        self._native_K = None if K is None else np.array(K, dtype=np.float64)
        self._input_K.clear()

    def label_free_summary(self) -> dict[str, float]:
        """The label-free checks over the recent pairs (`CheckHistory.summary`), for
        /diagnostics and logs."""
        return self.checks.summary()

    def fork(self, model: TrackerNetwork) -> Tracker:
        """A tracker in this one's state (anchor, pose, time lines, period estimate, options)
        that runs ``model`` as given; pushing frames to one leaves the other as it was."""
        twin = copy.copy(self)
        twin.model = model
        twin._periods = self._periods.copy()
        twin._timeline = copy.copy(self._timeline)
        twin._pose = self._pose.copy()
        twin.motion_filter = copy.deepcopy(self.motion_filter)
        twin.checks = copy.deepcopy(self.checks)
        return twin

    def push(
        self, rgb: NDArray[np.uint8], stamp_ns: int, prepared: torch.Tensor | None = None
    ) -> TrackedPose | None:
        """Take one frame (HxWx3 uint8 RGB, stamp in integer ns); None for a frame between
        keyframes, else what the tracker did (module docstring). Raises FrameError for a frame
        that is no HxWx3 uint8 array or that the crop does not fit.

        ``prepared``: the frame's network input [1, 3, H, W] as this tracker or a fork made it
        (`last_input`); given, the frame is not preprocessed again (only ``rgb``'s shape is
        read). `last_input` is the input this push made or took (None: it did not need one)."""
        started = time.perf_counter()
        self.last_input = None
        check_frame(rgb, self.crop)
        stamp_ns = int(stamp_ns)
        self._periods.observe(stamp_ns)
        previous_ns = self._timeline.last_ns
        step = self._timeline.step(stamp_ns, self._jump_limit_ns())
        if step.verdict is StampVerdict.STALE:
            detail = f"stamp {stamp_ns} ns is not after the previous frame's {previous_ns} ns"
            return self._answer(
                TrackState.OUT_OF_ORDER, stamp_ns, started, detail=detail, reason="stale"
            )
        if step.verdict is StampVerdict.HELD:
            detail = (
                f"stamp jumps {step.jump_ns * 1e-9:+.3f} s from the previous frame's: ignored "
                "unless the next frame confirms the jump"
            )
            return self._answer(
                TrackState.OUT_OF_ORDER, stamp_ns, started, detail=detail, reason="time_jump"
            )
        if step.verdict is StampVerdict.JUMPED:
            self._anchor = None  # it belongs to the old time line
        # A held size change is judged by this frame only, as a held stamp jump is.
        held_shape, self._held_shape = self._held_shape, None
        native_shape = (int(rgb.shape[0]), int(rgb.shape[1]))
        problem = self.frame_check.shape_problem(*native_shape)
        if problem is not None:
            return self._reject(stamp_ns, started, *problem)
        anchor = self._anchor
        resized = anchor is not None and anchor.native_shape != native_shape
        if anchor is not None and resized and held_shape != native_shape:
            self._held_shape = native_shape
            detail = (
                f"frame size (HxW) {native_shape} differs from the anchor's "
                f"{anchor.native_shape}: skipped unless the next frame confirms the change"
            )
            return self._reject(stamp_ns, started, "size_change", detail)
        span = self._span(stamp_ns)
        if anchor is not None and not resized and (span is None or span < self._keyframe_span):
            return None

        if prepared is None:
            image = prepare_frame(rgb, self.input_size, self.crop)
            prepared = torch.from_numpy(image)[None].to(self.device)
        else:
            image = prepared[0].to("cpu").numpy()
        self.last_input = prepared
        problem = self.frame_check.problem(image)
        if problem is not None:
            if resized:
                self._anchor = None  # the confirmed new size can no longer pair with it
            return self._reject(stamp_ns, started, *problem)
        frame = _Anchor(stamp_ns, native_shape, prepared)
        if step.verdict is StampVerdict.JUMPED:
            detail = (
                f"time jumped {step.jump_ns * 1e-9:+.3f} s (confirmed by the next frame): "
                "a new time line, pose held"
            )
            return self._reanchor(frame, started, detail, "time_jump")
        if anchor is None:
            if self._started:
                return self._reanchor(frame, started, "recovered from lost tracking", "recovered")
            return self._reanchor(
                frame, started, "first frame: at the initial pose", "", TrackState.INITIALIZED
            )
        if resized:
            sizes = f"{anchor.native_shape} to {native_shape}"
            detail = f"frame size (HxW) changed from {sizes} (confirmed by the next frame)"
            return self._reanchor(frame, started, detail, "size_change")
        assert span is not None  # with an anchor and no size change, None returned above
        if not self._within_window(span):
            detail = (
                f"gap: {span:.2f} frame periods since the anchor frame, more than "
                f"{self._latest_name()} {self.keyframe_rule.latest_span} + tolerance "
                f"{self.pairing_tolerance}"
            )
            return self._reanchor(frame, started, detail, "gap")
        if self.keyframe_rule.adaptive:
            frame.tracks = self._tracks(anchor, frame)
            if not self.keyframe_rule.ready(span, frame.tracks.median_motion_px()):
                return None  # a frame between keyframes: too little image motion yet
        return self._track(anchor, frame, started)

    def run(self, frames: Iterable[tuple[NDArray[np.uint8], int]]) -> Iterator[TrackedPose]:
        """Push ``(rgb, stamp_ns)`` pairs in order and yield every non-None answer."""
        for rgb, stamp_ns in frames:
            answer = self.push(rgb, stamp_ns)
            if answer is not None:
                yield answer

    def _jump_limit_ns(self) -> int:
        """How far (ns) a stamp may be from the previous frame's before it is a jump of time."""
        periods = max(PERIOD_JUMP_PERIODS, 2.0 * self._pairing_window)
        return jump_limit_ns(self.frame_period_ns, periods)

    def _latest_name(self) -> str:
        return "keyframe_max_span" if self.keyframe_rule.adaptive else "stride"

    def _within_window(self, span: float) -> bool:
        """Whether ``span`` (frame periods since the anchor), rounded to whole periods, is at
        most the latest keyframe's span + tolerance."""
        return math.floor(span + 0.5) <= self._pairing_window

    def _span(self, stamp_ns: int) -> float | None:
        """Frame periods between the anchor's stamp and ``stamp_ns`` (None: unknown)."""
        period = self.frame_period_ns
        if self._anchor is None or period is None:
            return None
        return (stamp_ns - self._anchor.stamp_ns) / period

    def _predict(
        self, anchor: _Anchor, tensor: torch.Tensor, *, reuse: bool = True
    ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None, Any]:
        """The network's relative pose vector [7] anchor -> frame, its Laplace log-scales [6]
        (None where the network gives none), and the frame's feature cache.
        ``reuse`` False uses no cached features (an extra pair, e.g. the consistency check)."""
        with torch.inference_mode():
            detailed = getattr(self.model, "predict_detailed", None)
            if detailed is not None and self.fusion:
                out = detailed(anchor.tensor, tensor, anchor.cache if reuse else None)
                log_scale = None if out.log_scale is None else _numpy(out.log_scale[0])
                return _numpy(out.pose[0]), log_scale, out.cache
            if self.reuse_features:
                prev_cache = anchor.cache if reuse else None
                out, cache = self.model.predict_pair(anchor.tensor, tensor, prev_cache=prev_cache)
            else:
                out, cache = self.model(anchor.tensor, tensor), None
        return _numpy(out[0]), None, cache

    def _intrinsics_at_input(self, native_shape: tuple[int, int]) -> NDArray[np.float64]:
        """K at the network input for frames of ``native_shape`` (height, width)."""
        if native_shape not in self._input_K:
            if self._native_K is None:
                K = default_intrinsics(*self.input_size)
            else:
                box = resolve_crop(self.crop, native_shape[1], native_shape[0])
                K = scale_intrinsics(self._native_K, native_shape, box, self.input_size)
            self._input_K[native_shape] = K
        return self._input_K[native_shape]

    def _track(self, anchor: _Anchor, frame: _Anchor, started: float) -> TrackedPose:
        vector, log_scale, frame.cache = self._predict(anchor, frame.tensor)
        # The output layer (``PoseOutput``) gives a unit quaternion whenever its input is finite,
        # and a finite relative pose chained onto a finite rigid pose stays finite: what can go
        # wrong is a non-finite output (e.g. NaN weights), and it never reaches the trajectory.
        finite_scale = log_scale is None or bool(np.all(np.isfinite(log_scale)))
        if not np.all(np.isfinite(vector)) or not finite_scale:
            detail = f"network output not finite: {vector.tolist()}"
            return self._reject(frame.stamp_ns, started, "bad_output", detail)
        network = vec_to_pose(vector)
        ratio, motion_px = math.nan, math.nan
        if self.image_check:
            tracks = frame.tracks if frame.tracks is not None else self._tracks(anchor, frame)
            K = self._intrinsics_at_input(frame.native_shape)
            ratio = image_check_ratio(tracks, network, K)
            motion_px = tracks.median_motion_px()
        consistency = self._consistency(frame, network)
        period = self.frame_period_ns
        span = self.frame_stride if period is None else (frame.stamp_ns - anchor.stamp_ns) / period
        variance = None if log_scale is None else network_variance(log_scale)
        fused = self.motion_filter.update(pose_to_motion(network), variance, span, ratio)
        self.checks.add(ratio, consistency, fused, motion_px)
        pair_variance: NDArray[np.float64] | None
        if self.fusion:
            relative, pair_variance = motion_to_pose(fused.motion), fused.variance
        else:
            relative, pair_variance = network, variance
        if pair_variance is not None:
            if self._covariance is None:
                calibration = self.covariance_calibration
                tau = 0.0 if calibration is None else calibration.correlation_frames
                self._covariance = PoseCovariance.start(tau)
            self._covariance = self._covariance.after_pair(relative, pair_variance, span)
        self._before_anchor = (anchor, network)
        self._pose = self._pose @ relative
        self._chain_length += 1
        self._anchor = frame
        return self._answer(
            TrackState.TRACKING,
            frame.stamp_ns,
            started,
            relative=relative,
            anchor_stamp_ns=anchor.stamp_ns,
            network_relative=network,
            fusion=fused,
            image_ratio=ratio,
            image_motion_px=motion_px,
            consistency=consistency,
        )

    def _tracks(self, anchor: _Anchor, frame: _Anchor) -> SparseTracks:
        """Sparse tracks from the anchor's network input to the frame's, inside the anchor's
        lit field of view."""
        valid = anchor.tensor[0].mean(dim=0).cpu().numpy() > self.frame_check.dark_level
        return track_points(anchor.grey(), frame.grey(), valid)

    def _consistency(
        self, frame: _Anchor, network: NDArray[np.float64]
    ) -> tuple[float, float] | None:
        """Every ``consistency_interval``-th pair: the network's double pair (anchor before
        anchor -> frame) against the last two pairs composed (`composition_disagreement`)."""
        interval = self.consistency_interval
        if interval == 0 or self._before_anchor is None or (self._chain_length + 1) % interval:
            return None
        before, first = self._before_anchor
        if before.native_shape != frame.native_shape:
            return None
        vector, _scale, _cache = self._predict(before, frame.tensor, reuse=False)
        if not np.all(np.isfinite(vector)):
            return None
        return composition_disagreement(first, network, vec_to_pose(vector))

    def _reanchor(
        self,
        frame: _Anchor,
        started: float,
        detail: str,
        reason: str,
        state: TrackState = TrackState.REANCHORED,
    ) -> TrackedPose:
        self._anchor = frame
        self._started = True
        self._before_anchor = None
        if self._covariance is not None and state is TrackState.REANCHORED:
            # The motion over a gap is unknown: the prior's spread over it, at least.
            period = self.frame_period_ns
            span = self.frame_stride if period is None else self.frame_stride + 1
            _motion, spread = self.motion_filter.predict(span)
            self._covariance = self._covariance.after_gap(spread)
        return self._answer(state, frame.stamp_ns, started, detail=detail, reason=reason)

    def _reject(self, stamp_ns: int, started: float, reason: str, detail: str) -> TrackedPose:
        """Skip a frame that failed: REJECTED while the anchor can still pair with a later
        frame (or before the first good frame), else LOST (the anchor is dropped)."""
        anchor = self._anchor
        if anchor is None and not self._started:
            detail = f"{detail}; skipped, waiting for the first good frame"
            return self._answer(TrackState.REJECTED, stamp_ns, started, detail=detail,
                                reason=reason)  # fmt: skip
        span = self._span(stamp_ns)
        if anchor is not None and (span is None or self._within_window(span)):
            detail = f"{detail}; skipped, the anchor kept"
            return self._answer(TrackState.REJECTED, stamp_ns, started, detail=detail,
                                reason=reason)  # fmt: skip
        self._anchor = None
        return self._answer(TrackState.LOST, stamp_ns, started, detail=detail, reason=reason)

    def _answer(
        self,
        state: TrackState,
        stamp_ns: int,
        started: float,
        *,
        relative: NDArray[np.float64] | None = None,
        anchor_stamp_ns: int | None = None,
        detail: str = "",
        reason: str = "",
        network_relative: NDArray[np.float64] | None = None,
        fusion: FusedMotion | None = None,
        image_ratio: float = math.nan,
        image_motion_px: float = math.nan,
        consistency: tuple[float, float] | None = None,
    ) -> TrackedPose:
        return TrackedPose(
            stamp_ns=stamp_ns,
            pose=self._pose.copy(),
            state=state,
            chain_length=self._chain_length,
            processing_s=time.perf_counter() - started,
            relative=relative,
            anchor_stamp_ns=anchor_stamp_ns,
            detail=detail,
            reason=reason,
            network_relative=network_relative,
            fusion=fusion,
            covariance=None if self._covariance is None else self._covariance.pose,
            image_ratio=image_ratio,
            image_motion_px=image_motion_px,
            consistency=consistency,
        )


def _numpy(tensor: torch.Tensor) -> NDArray[np.float64]:
    """A float64 numpy copy of ``tensor`` on the CPU."""
    return tensor.detach().to("cpu", torch.float64).numpy()


def _config_input_size(model: torch.nn.Module) -> tuple[int, int]:
    """The ``(height, width)`` the model was configured for (``model.config.input_size``)."""
    config = getattr(model, "config", None)
    size = getattr(config, "input_size", None)
    if size is None:
        raise ValueError("input_size: not given and the model has no config.input_size")
    return int(size[0]), int(size[1])
