"""Keyframe pairs in flight on several cores: a Tracker's answers for a whole stream of frames.

`Tracker.push` runs the network for each keyframe pair before it takes the next frame, so one
pair at a time can use a second core only through the engine's intra-op threads. Offline, with
the frames at hand, the pairs are known ahead: which frames are keyframes and which anchor each
pairs with follows from the stamps and the frame check, not from the network's output, except
when an output is not finite (that keyframe is rejected and the anchor kept). `answers`
therefore, with ``workers`` > 1:

1. pushes each frame first through a *schedule*: a fork of the tracker (`Tracker.fork`) whose
   network answers "no motion" at once and records each pair it is asked for;
2. runs each recorded pair on a pool of ``workers`` threads, one engine thread each: the pair's
   new frame is encoded (``encode_frame``) and handed on to the next pair, then the pose head
   (``pair_head``) runs with the anchor's encoding from the pair before, so consecutive pairs
   overlap on different cores;
3. pushes the same frames, a few keyframes behind, through the tracker itself, whose network
   call takes the worker's result for the same two frames (checked tensor by tensor).

The answers are those of pushing the frames one by one (the same states, poses and details;
``processing_s`` is what the tracker waited). Should an output not be finite, the next pair the
tracker asks for is not the scheduled one: the waiting results are dropped, that pair is run on
the spot and the schedule is forked anew from the tracker. An error the schedule meets (a frame
that is no image) is raised when the tracker itself reaches that frame, as without workers.

Each frame is preprocessed once: the schedule's network input for a frame (`Tracker.last_input`)
is what the tracker is given for it. The frames waiting for the tracker are bounded by
``max_frames`` (`PairsInFlight.must_take`). No wait is unbounded: a pair that does not finish
within ``wait_s`` raises `PairTimeout` naming it. A dropped pair's error is logged and counted
(`PairsInFlight.dropped_errors`), never lost.

`PairsInFlight` is the same for a live stream, one frame at a time: the tracker node feeds
each frame as it arrives and publishes each answer as soon as its pair is done (in order), so a
second core runs the next keyframe's pair while the first is still busy. `answers` is its
offline loop. Used by ``remote evaluate --workers``, ``remote bench`` and the tracker node's
``pair_workers``.
"""

from __future__ import annotations

import logging
from collections import Counter, deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import CancelledError, Future, ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Generic, TypeVar, cast

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from remote_core.frames import FrameError
from remote_core.geometry import pose_to_vec
from remote_core.models.remote import PairOutput, head_output, pair_output
from remote_core.tracked_pose import TrackedPose
from remote_core.tracker import Tracker

if TYPE_CHECKING:
    from remote_core.perf.inference import TrackerNetwork

Tag = TypeVar("Tag")

_NO_MOTION = torch.from_numpy(pose_to_vec(np.eye(4))).to(torch.float32)[None]
_LOG = logging.getLogger(__name__)
WAIT_S = 120.0
"""Default of how long (s) any wait for a pair may take before `PairTimeout` (a pair takes
well under a second on the CPUs measured; this only turns a stuck worker into an error)."""


class PairTimeout(RuntimeError):
    """A keyframe pair (or the encoding handed to it) did not finish in time: a worker is
    stuck. The message names the pair's stamps and the limit."""


def answers(
    tracker: Tracker, frames: Iterable[tuple[NDArray[np.uint8], int]], workers: int = 1
) -> Iterator[tuple[int, TrackedPose]]:
    """``(position of the frame in frames, answer)`` for every frame whose ``tracker.push``
    answer is not None, in order; ``frames`` are ``(HxWx3 uint8 RGB, stamp ns)``. With
    ``workers`` > 1 the pairs run on that many threads (module docstring), each engine on one
    thread for the duration; ``tracker`` must then reuse features and run on the CPU."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if workers == 1:
        for position, (rgb, stamp_ns) in enumerate(frames):
            answer = tracker.push(rgb, stamp_ns)
            if answer is not None:
                yield position, answer
        return
    with PairsInFlight[int](tracker, workers, depth=workers + 1) as pairs:
        for position, (rgb, stamp_ns) in enumerate(frames):
            pairs.push(rgb, stamp_ns, position)
            while pairs.must_take():
                yield from _given(pairs.take_oldest())
        while pairs.waiting:
            yield from _given(pairs.take_oldest())


def overlap_refusal(tracker: Tracker) -> str | None:
    """Why ``tracker``'s pairs cannot be in flight on several workers (they need the per-frame
    encodings of ``reuse_features`` and the CPU), or None when they can."""
    if tracker.reuse_features and tracker.device.type == "cpu":
        return None
    return (
        "needs a tracker on the CPU with reuse_features on, got device "
        f"{tracker.device}, reuse_features {tracker.reuse_features}"
    )


def _given(answer: tuple[int, TrackedPose | None]) -> Iterator[tuple[int, TrackedPose]]:
    if answer[1] is not None:
        yield answer[0], answer[1]


@dataclass
class _Pair:
    """One scheduled pair: its two preprocessed frames, the new frame's encoding (set by the
    worker as soon as it has it, or cancelled with the pair) and the worker's `PairOutput`
    (pose, uncertainty, flow and encoding)."""

    prev: Tensor
    cur: Tensor
    stamps: str
    """``"anchor stamp -> frame stamp ns"``, for messages."""
    cur_cache: Future[Any] = field(default_factory=Future)
    result: Future[PairOutput] | None = None

    def on_result_done(self, result: Future[PairOutput]) -> None:
        """A pair cancelled before a worker ran it (even one a worker had already dequeued)
        never sets its encoding: cancel that too, so the next pair does not wait for it."""
        if result.cancelled():
            self.cur_cache.cancel()


class _ScheduleNet:
    """The schedule fork's network: "no motion" at once, each pair it is asked for recorded."""

    def __init__(self) -> None:
        self.asked: list[tuple[Tensor, Tensor]] = []

    def predict_pair(
        self, prev: Tensor, cur: Tensor, prev_cache: Any = None
    ) -> tuple[Tensor, None]:
        self.asked.append((prev, cur))
        return _NO_MOTION, None

    def predict_detailed(self, prev: Tensor, cur: Tensor, prev_cache: Any = None) -> PairOutput:
        self.asked.append((prev, cur))
        return PairOutput(_NO_MOTION, None, None, None)  # type: ignore[arg-type]  # no encodings


class _WorkerResults:
    """The tracker's network during a pipelined run: the scheduled pairs' results, in order."""

    def __init__(
        self, net: Any, workers: int, on_done: Callable[[], None] | None, wait_s: float
    ) -> None:
        self.net = net
        self.pool = ThreadPoolExecutor(workers, thread_name_prefix="pair")
        self.queue: deque[_Pair] = deque()
        self.diverged = False
        self.on_done = on_done
        self.wait_s = wait_s
        self.dropped_errors: Counter[str] = Counter()
        self.last_dropped_error = ""

    def submit(self, prev: Tensor, cur: Tensor, stamps: str) -> _Pair:
        """Schedule the pair prev -> cur; the previous pair's new frame, if it is ``prev``,
        hands its encoding on."""
        before = self.queue[-1] if self.queue else None
        handed = before.cur_cache if before is not None and before.cur is prev else None
        pair = _Pair(prev, cur, stamps)
        pair.result = self.pool.submit(self._work, pair, handed)
        pair.result.add_done_callback(pair.on_result_done)
        if self.on_done is not None:
            on_done = self.on_done
            pair.result.add_done_callback(lambda _result: on_done())
        self.queue.append(pair)
        return pair

    def _work(self, pair: _Pair, handed: Future[Any] | None) -> PairOutput:
        with torch.inference_mode():
            try:
                cur_cache = self.net.encode_frame(pair.cur)
            except BaseException as exc:
                pair.cur_cache.set_exception(exc)
                raise
            pair.cur_cache.set_result(cur_cache)
            if handed is None:
                prev_cache = self.net.encode_frame(pair.prev)
            else:
                prev_cache = self._wait(handed, pair, "the anchor's encoding for")
            return head_output(self.net, pair.prev, pair.cur, prev_cache, cur_cache)

    def _wait(self, future: Future[Any], pair: _Pair, what: str) -> Any:
        """``future.result()`` within ``wait_s``, else `PairTimeout` naming ``pair``."""
        try:
            return future.result(timeout=self.wait_s)
        except FutureTimeout:
            raise PairTimeout(
                f"{what} pair {pair.stamps} not done within {self.wait_s:g} s: a pair worker "
                "is stuck"
            ) from None

    def predict_detailed(self, prev: Tensor, cur: Tensor, prev_cache: Any = None) -> PairOutput:
        """What the tracker's ``predict_detailed`` call gets: the next scheduled result when it
        is for these two frames, else (the schedule went astray) the network's answer now
        (uncertainty and flow None where the network gives none)."""
        if self.queue:
            pair = self.queue[0]
            if torch.equal(pair.prev, prev) and torch.equal(pair.cur, cur):
                self.queue.popleft()
                assert pair.result is not None
                return self._wait(pair.result, pair, "the result of")
        self.diverged = True
        self.drop()
        return pair_output(self.net, prev, cur, prev_cache)

    def predict_pair(self, prev: Tensor, cur: Tensor, prev_cache: Any = None) -> tuple[Tensor, Any]:
        """`predict_detailed`'s pose and encoding."""
        out = self.predict_detailed(prev, cur, prev_cache)
        return out.pose, out.cache

    def drop(self) -> None:
        """Forget every scheduled pair: waiting ones cancelled, running ones finished (each
        within ``wait_s``); a dropped pair's error is logged and counted by its class name."""
        queue, self.queue = self.queue, deque()
        for pair in queue:
            assert pair.result is not None
            pair.result.cancel()
        for pair in queue:
            assert pair.result is not None
            if pair.result.cancelled():
                continue
            try:
                error = pair.result.exception(timeout=self.wait_s)
            except FutureTimeout:
                error = PairTimeout(
                    f"dropped pair {pair.stamps} not done within {self.wait_s:g} s: a pair "
                    "worker is stuck"
                )
            if error is not None and not isinstance(error, CancelledError):
                self._count_dropped(pair, error)

    def _count_dropped(self, pair: _Pair, error: BaseException) -> None:
        kind = type(error).__name__
        self.dropped_errors[kind] += 1
        self.last_dropped_error = f"{kind}: {error}"
        _LOG.warning("a dropped keyframe pair %s had failed: %s: %s", pair.stamps, kind, error)


def _done(pair: _Pair) -> bool:
    return pair.result is not None and pair.result.done()


def _as_network(stand_in: _ScheduleNet | _WorkerResults) -> TrackerNetwork:
    """A stand-in typed as the network it replaces: the tracker (with ``reuse_features``) only
    calls ``predict_pair``, which both stand-ins have."""
    return cast("TrackerNetwork", stand_in)


@contextmanager
def _one_engine_thread(net: Any) -> Iterator[None]:
    """torch (and an ONNX Runtime network's sessions) on one thread each, restored after."""
    torch_threads = torch.get_num_threads()
    engine = (net.threads, net.parallel_branches) if hasattr(net, "set_threads") else None
    torch.set_num_threads(1)
    if engine is not None and engine != (1, False):
        net.set_threads(1, False)
    try:
        yield
    finally:
        torch.set_num_threads(torch_threads)
        if engine is not None and engine != (1, False):
            net.set_threads(*engine)


@dataclass
class _Waiting(Generic[Tag]):
    """A frame pushed to the schedule, not yet through the tracker."""

    tag: Tag
    rgb: NDArray[np.uint8]
    stamp_ns: int
    planned: bool = False
    """False when the schedule's push raised (the tracker will raise it itself)."""
    pairs: list[_Pair] = field(default_factory=list)
    """The pairs the schedule asked for at this frame (none between keyframes)."""
    prepared: Tensor | None = None
    """The frame's network input, once the schedule made it."""

    def ready(self) -> bool:
        """True when the tracker can take this frame without waiting for a worker."""
        return all(p.result is not None and p.result.done() for p in self.pairs)

    def held_bytes(self) -> int:
        """Bytes of pixels this frame keeps (native RGB and network input)."""
        native = self.rgb.nbytes if isinstance(self.rgb, np.ndarray) else 0
        prepared = 0 if self.prepared is None else self.prepared.nbytes
        return native + prepared


class PairsInFlight(Generic[Tag]):
    """``tracker`` with its keyframe pairs on ``workers`` threads (module docstring), fed one
    frame at a time; each frame carries a ``tag`` (the caller's: a position, a message's
    header) that comes back with its answer.

    ``push`` schedules a frame and returns at once; ``take_oldest`` gives the oldest frame's
    answer, waiting for its pair unless `oldest_ready`: answers come in the order pushed.
    ``depth`` is the number of scheduled pairs `over_depth` allows (default ``workers``: one
    per worker, so no pair waits for a thread); `must_take` also bounds the waiting frames by
    ``max_frames``, so the pixels held stay within ``max_frames`` frames (native and network
    input) whatever the frames are (`held_bytes`). ``wait_s`` bounds every wait for a pair
    (`PairTimeout`). ``on_done`` is called (on a worker thread) when
    any pair is done, so a caller waiting for frames can wake up. While it is open the
    tracker's network is replaced and each engine runs one thread; ``close`` (or the ``with``
    block's end) restores both. After changing the tracker (``reset``, its frame check), call
    `restart_schedule`. ValueError unless the tracker reuses features on the CPU.
    """

    def __init__(
        self,
        tracker: Tracker,
        workers: int,
        depth: int | None = None,
        on_done: Callable[[], None] | None = None,
        wait_s: float = WAIT_S,
    ) -> None:
        if workers < 2:
            raise ValueError(f"PairsInFlight: workers must be >= 2, got {workers}")
        refusal = overlap_refusal(tracker)
        if refusal is not None:
            raise ValueError(f"workers > 1 {refusal}")
        self.tracker = tracker
        self.workers = workers
        self.net = tracker.model
        self.depth = workers if depth is None else depth
        self.max_frames = self.depth * (tracker.keyframe_rule.latest_span + 2) + 1
        """Frames the tracker may be behind by (frames between keyframes included)."""
        self._results = _WorkerResults(self.net, workers, on_done, wait_s)
        self._waiting: deque[_Waiting[Tag]] = deque()
        self._schedule = _ScheduleNet()
        self._fork = tracker.fork(_as_network(self._schedule))
        self._stack = ExitStack()
        self._stack.enter_context(_one_engine_thread(self.net))
        self._stack.callback(self._results.pool.shutdown, cancel_futures=True)
        self._stack.callback(self._results.drop)
        self._stack.callback(setattr, tracker, "model", self.net)
        tracker.model = _as_network(self._results)

    def __enter__(self) -> PairsInFlight[Tag]:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Drop what is scheduled, stop the workers, give the tracker its network back."""
        self._stack.close()

    @property
    def waiting(self) -> int:
        """Frames pushed whose answers have not been taken."""
        return len(self._waiting)

    def over_depth(self) -> bool:
        """True when more than ``depth`` scheduled pairs wait for the tracker."""
        return len(self._results.queue) > self.depth

    def must_take(self) -> bool:
        """True when the caller must take the oldest answer before pushing another frame:
        `over_depth`, or more than ``max_frames`` frames waiting."""
        return self.over_depth() or self.waiting > self.max_frames

    def held_bytes(self) -> int:
        """Bytes of frame pixels the waiting frames hold (native RGB or network input); safe
        to read from another thread."""
        return sum(frame.held_bytes() for frame in tuple(self._waiting))

    @property
    def busy(self) -> int:
        """Scheduled pairs not done yet (running or waiting for a worker); safe to read from
        another thread."""
        return sum(1 for pair in tuple(self._results.queue) if not _done(pair))

    @property
    def dropped_errors(self) -> Counter[str]:
        """Errors of pairs that were dropped before the tracker took them (a schedule that
        went astray, a reset), by exception class name; each is also logged."""
        return self._results.dropped_errors

    @property
    def last_dropped_error(self) -> str:
        """``"Class: message"`` of the last dropped pair's error ("" before the first)."""
        return self._results.last_dropped_error

    def observe_stamp(self, stamp_ns: int) -> None:
        """`Tracker.observe_stamp` for the tracker and its schedule (thread-safe)."""
        self.tracker.observe_stamp(stamp_ns)
        self._fork.observe_stamp(stamp_ns)

    def push(self, rgb: NDArray[np.uint8], stamp_ns: int, tag: Tag) -> None:
        """Schedule one frame (HxWx3 uint8 RGB, stamp ns): its pair, if it makes one, starts
        on a free worker."""
        frame = _Waiting(tag, rgb, stamp_ns)
        self._plan(frame)
        self._waiting.append(frame)

    @property
    def oldest_tag(self) -> Tag:
        """The tag of the oldest waiting frame (IndexError when none waits)."""
        return self._waiting[0].tag

    def oldest_ready(self) -> bool:
        """True when the oldest waiting frame's pairs are done (`take_oldest` will not wait)."""
        return bool(self._waiting) and self._waiting[0].ready()

    def take_oldest(self) -> tuple[Tag, TrackedPose | None]:
        """Push the oldest waiting frame through the tracker (waiting for its pair): ``(tag,
        answer)``; raises what ``tracker.push`` raises. The schedule is forked anew when the
        tracker left it (an output that was not finite, a frame the schedule failed on)."""
        frame = self._waiting.popleft()
        try:
            answer = self.tracker.push(frame.rgb, frame.stamp_ns, frame.prepared)
        finally:
            if self._results.diverged or not frame.planned:
                self.restart_schedule()
        return frame.tag, answer

    def restart_schedule(self) -> None:
        """Drop every scheduled pair and fork the schedule anew from the tracker's state; the
        frames still waiting are scheduled again."""
        self._results.drop()
        self._results.diverged = False
        self._schedule = _ScheduleNet()
        self._fork = self.tracker.fork(_as_network(self._schedule))
        for frame in self._waiting:
            self._plan(frame)

    def _plan(self, frame: _Waiting[Tag]) -> None:
        """Push one frame through the schedule fork and submit the pairs it asked for; keep
        its network input for the tracker. ``planned`` False when the push raised
        FrameError (the frame is no image: the tracker raises it for that frame); any other
        error is raised, and the schedule forked anew at the next `take_oldest`."""
        anchor_ns = self._fork.anchor_stamp_ns
        try:
            self._fork.push(frame.rgb, frame.stamp_ns, frame.prepared)
        except FrameError:
            frame.planned, frame.pairs = False, []
            return
        except Exception:
            self._results.diverged = True
            raise
        finally:
            asked, self._schedule.asked = self._schedule.asked, []
        stamps = f"{anchor_ns} -> {frame.stamp_ns} ns"
        frame.planned = True
        frame.pairs = [self._results.submit(prev, cur, stamps) for prev, cur in asked]
        if self._fork.last_input is not None:
            frame.prepared = self._fork.last_input
