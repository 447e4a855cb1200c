"""Pairs in flight on worker threads give the answers of pushing frame by frame (issue 14)."""

from __future__ import annotations

import dataclasses
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import Tensor, nn

from remote_core import tracker as tracker_module
from remote_core.frames import FrameCheck, FrameError, prepare_frame
from remote_core.models.export import export_split_onnx
from remote_core.perf.onnx_backend import OnnxPoseNet
from remote_core.pipeline import PairsInFlight, PairTimeout, answers
from remote_core.tracked_pose import TrackState
from remote_core.tracker import Tracker
from remote_ros.testing.frame_publisher import synthetic_frame

SIZE = 64
PERIOD = 100_000_000
STRIDE = 2


@pytest.fixture(scope="module")
def model(remote64) -> nn.Module:
    return remote64


def _stream(count: int = 40) -> list[tuple[np.ndarray, int]]:
    """Frames at 10 Hz with what a real stream has: two dropped frames (a gap beyond the
    pairing window), two black frames (rejected, anchor kept) and a confirmed jump of time."""
    stamps = [i * PERIOD for i in range(count) if i not in (11, 12, 13)]
    stamps = [s if s < 30 * PERIOD else s + 50 * PERIOD for s in stamps]
    frames = [synthetic_frame(i, 72, 96) for i in range(len(stamps))]
    if len(frames) > 21:
        frames[20] = frames[21] = np.zeros_like(frames[20])
    return list(zip(frames, stamps, strict=True))


def _tracker(net: nn.Module) -> Tracker:
    return Tracker(net, frame_stride=STRIDE, precision="fp32", frame_period_ns=PERIOD)


def _collect(tracker: Tracker, stream, workers: int) -> list[tuple[int, TrackedSummary]]:
    return [(i, _summary(a)) for i, a in answers(tracker, stream, workers)]


TrackedSummary = tuple[str, str, int, np.ndarray]


def _summary(answer) -> TrackedSummary:
    return answer.state.value, answer.reason, answer.stamp_ns, answer.pose


def _assert_same(got, expected) -> None:
    assert [g[0] for g in got] == [e[0] for e in expected]
    for (_, (state, reason, stamp, pose)), (_, (e_state, e_reason, e_stamp, e_pose)) in zip(
        got, expected, strict=True
    ):
        assert (state, reason, stamp) == (e_state, e_reason, e_stamp)
        np.testing.assert_allclose(pose, e_pose, atol=1e-9, rtol=0)


def test_two_workers_answer_as_one_push_at_a_time(model) -> None:
    stream = _stream()
    one_at_a_time = list(answers(_tracker(model), stream, 1))
    expected = [(i, _summary(a)) for i, a in one_at_a_time]
    # The self-consistency check runs one more pair head every consistency_interval pairs.
    checked = sum(a.consistency is not None for _, a in one_at_a_time)
    assert checked >= 1
    states = {state for _, (state, *_rest) in expected}
    assert {"initialized", "tracking", "rejected", "reanchored"} <= states
    tracked = len([s for _, (s, *_r) in expected if s == "tracking"])
    assert tracked >= 10
    for workers in (2, 3):
        net = _WatchedNet(model)
        _assert_same(_collect(_tracker(net), stream, workers), expected)
        # Every pair ran on the workers, none at once on the tracker's thread.
        assert net.whole_pairs == 0 and len(net.head_threads) == tracked + checked
        assert all(name.startswith("pair") for name in net.head_threads)
    assert torch.get_num_threads() == 1  # the fixture's, restored


class _WatchedNet(nn.Module):
    """A PoseNet that records the thread of each head call and which calls ran the whole
    pair at once; its output is NaN for pairs ending on the frame of ``poisoned_mean``."""

    inference_precision = "fp32"

    def __init__(self, model: nn.Module, poisoned_mean: float | None = None):
        super().__init__()
        self.model, self.config, self.poisoned_mean = model, model.config, poisoned_mean
        self.head_threads: list[str] = []
        self.whole_pairs = 0

    def encode_frame(self, frame: Tensor):
        return self.model.encode_frame(frame)

    def pair_head(self, prev: Tensor, cur: Tensor, prev_cache, cur_cache) -> Tensor:
        self.head_threads.append(threading.current_thread().name)
        out = self.model.pair_head(prev, cur, prev_cache, cur_cache)
        if self.poisoned_mean is not None and abs(float(cur.mean()) - self.poisoned_mean) < 1e-7:
            return torch.full_like(out, float("nan"))
        return out

    def predict_pair(self, prev: Tensor, cur: Tensor, prev_cache=None):
        self.whole_pairs += 1
        prev_cache = self.encode_frame(prev) if prev_cache is None else prev_cache
        cur_cache = self.encode_frame(cur)
        return self.pair_head(prev, cur, prev_cache, cur_cache), cur_cache

    def pair_head_detailed(self, prev: Tensor, cur: Tensor, prev_cache, cur_cache):
        """`pair_head` with the network's flow and uncertainty (the tracker's fusion input)."""
        out = self.model.pair_head_detailed(prev, cur, prev_cache, cur_cache)
        return dataclasses.replace(out, pose=self.pair_head(prev, cur, prev_cache, cur_cache))

    def predict_detailed(self, prev: Tensor, cur: Tensor, prev_cache=None):
        self.whole_pairs += 1
        prev_cache = self.encode_frame(prev) if prev_cache is None else prev_cache
        cur_cache = self.encode_frame(cur)
        return self.pair_head_detailed(prev, cur, prev_cache, cur_cache)


def test_a_non_finite_output_leaves_the_schedule_and_the_answers_stay_the_same(model) -> None:
    stream = _stream()
    poisoned = float(prepare_frame(stream[6][0], (SIZE, SIZE), None).mean())
    net = _WatchedNet(model, poisoned)
    expected = _collect(_tracker(net), stream, workers=1)
    bad = [(i, reason) for i, (state, reason, *_r) in expected if state == "rejected"]
    assert (6, "bad_output") in bad
    # After the rejection the next frame pairs with the kept anchor: off the first schedule.
    assert next(s for i, (s, *_r) in expected if i == 7) == TrackState.TRACKING.value
    net.whole_pairs = 0
    _assert_same(_collect(_tracker(net), stream, workers=2), expected)
    assert net.whole_pairs == 1  # the pair after the rejection, then a new schedule


def test_a_frame_that_is_no_image_raises_where_it_does_one_push_at_a_time(model) -> None:
    stream = _stream()
    stream[9] = (stream[9][0].astype(np.float32), stream[9][1])

    def until_error(workers: int):
        got = []
        with pytest.raises(FrameError):
            for i, answer in answers(_tracker(model), stream, workers):
                got.append((i, _summary(answer)))
        return got

    expected = until_error(1)
    assert expected and expected[-1][0] < 9
    _assert_same(until_error(2), expected)


@pytest.mark.slow
def test_onnx_runtime_network_in_two_workers(model, tmp_path: Path) -> None:
    encoder, head, names = export_split_onnx(model, tmp_path)
    net = OnnxPoseNet(model, encoder, head, names, "fp32", threads=2)
    stream = _stream()
    expected = _collect(_tracker(net), stream, workers=1)
    _assert_same(_collect(_tracker(net), stream, workers=2), expected)
    assert net.threads == 2  # restored after the run


def test_workers_need_a_count_and_feature_reuse(model) -> None:
    with pytest.raises(ValueError, match="workers must be >= 1, got 0"):
        list(answers(_tracker(model), _stream(4), 0))
    tracker = Tracker(model, frame_stride=STRIDE, precision="fp32", reuse_features=False)
    with pytest.raises(ValueError, match="reuse_features on"):
        list(answers(tracker, _stream(4), 2))


def _live(tracker: Tracker, stream, workers: int, reset_at: int | None = None, on_done=None):
    """Feed ``stream`` as the node does: one push per frame, the answers whose pairs are done
    taken at once, the oldest waited for beyond one pair per worker; at ``reset_at`` the
    waiting frames are answered, the tracker reset and the schedule forked anew. Errors are
    collected as answers."""
    got: list[tuple[int, object]] = []

    def take(pairs: PairsInFlight[int]) -> None:
        tag = pairs.oldest_tag
        try:
            answer = pairs.take_oldest()[1]
            got.append((tag, None if answer is None else _summary(answer)))
        except FrameError as exc:
            got.append((tag, type(exc).__name__))

    with PairsInFlight[int](tracker, workers, on_done=on_done) as pairs:
        for position, (rgb, stamp_ns) in enumerate(stream):
            if position == reset_at:
                while pairs.waiting:
                    take(pairs)
                tracker.reset()
                pairs.restart_schedule()
            pairs.push(rgb, stamp_ns, position)
            while pairs.must_take():
                take(pairs)
            while pairs.oldest_ready():
                take(pairs)
        while pairs.waiting:
            take(pairs)
    return got


def _one_by_one(tracker: Tracker, stream, reset_at: int | None = None):
    got: list[tuple[int, object]] = []
    for position, (rgb, stamp_ns) in enumerate(stream):
        if position == reset_at:
            tracker.reset()
        try:
            answer = tracker.push(rgb, stamp_ns)
        except FrameError as exc:
            got.append((position, type(exc).__name__))
            continue
        got.append((position, _summary(answer) if answer is not None else None))
    return got


def _assert_same_live(got, expected) -> None:
    assert [g[0] for g in got] == [e[0] for e in expected]
    for (_, answer), (_, e_answer) in zip(got, expected, strict=True):
        if not isinstance(e_answer, tuple):
            assert answer == e_answer
            continue
        assert answer[:3] == e_answer[:3]
        np.testing.assert_allclose(answer[3], e_answer[3], atol=1e-9, rtol=0)


def test_live_pairs_in_flight_answer_every_frame_in_order_as_one_push_at_a_time(model) -> None:
    """The node's use: every frame's answer (None between keyframes included), a reset in
    the middle, a frame that is no image (raised for that frame only)."""
    stream = _stream()
    stream[25] = (stream[25][0].astype(np.float32), stream[25][1])
    expected = _one_by_one(_tracker(model), stream, reset_at=17)
    assert ("FrameError" in [a for _, a in expected]) and len(expected) == len(stream)
    states = {a[0] for _, a in expected if isinstance(a, tuple)}
    assert {"initialized", "tracking", "rejected", "reanchored"} <= states
    done = []
    net = _WatchedNet(model)
    got = _live(_tracker(net), stream, 2, reset_at=17, on_done=lambda: done.append(1))
    _assert_same_live(got, expected)
    tracked = [a for _, a in expected if isinstance(a, tuple) and a[0] == "tracking"]
    assert len(net.head_threads) >= len(tracked) and net.whole_pairs <= 2
    assert all(name.startswith("pair") for name in net.head_threads)
    assert len(done) >= len(net.head_threads)  # each pair's end woke the caller


def test_live_pairs_overlap_on_two_workers(model) -> None:
    """While the first pair's head runs, the next keyframe's pair starts on the other worker."""
    started, release = threading.Event(), threading.Event()
    overlapped = []

    class _Slow(_WatchedNet):
        def pair_head(self, prev, cur, prev_cache, cur_cache):
            if not started.is_set():
                started.set()
                overlapped.append(release.wait(10.0))
            elif not release.is_set():
                release.set()
            return super().pair_head(prev, cur, prev_cache, cur_cache)

    stream = _stream(12)
    expected = _one_by_one(_tracker(model), stream)
    _assert_same_live(_live(_tracker(_Slow(model)), stream, 2), expected)
    assert overlapped == [True]


def test_a_pair_cancelled_after_its_worker_dequeued_it_does_not_hang(model, monkeypatch) -> None:
    """Review item 1: a worker holds the first pair between taking it off the pool's queue and
    marking it running; the next pair waits for its encoding. Dropping both then finishes (the
    cancelled pair cancels its encoding) and the answers are still one push at a time's."""
    from concurrent.futures import thread as pool_thread

    original_run = pool_thread._WorkItem.run
    dequeued, release = threading.Event(), threading.Event()
    held: list[object] = []

    def run(item) -> None:
        if not held and threading.current_thread().name.startswith("pair"):
            held.append(item)
            dequeued.set()
            release.wait(30.0)
        original_run(item)

    monkeypatch.setattr(pool_thread._WorkItem, "run", run)
    stream = _stream(8)
    expected = _one_by_one(_tracker(model), stream)
    tracker = _tracker(model)
    got = []
    with PairsInFlight[int](tracker, 2) as pairs:
        for position, (rgb, stamp_ns) in enumerate(stream[:5]):
            pairs.push(rgb, stamp_ns, position)
        first, second = pairs._results.queue
        assert dequeued.wait(30.0)
        assert _wait_for(second.result.running)  # it waits for the first pair's encoding
        dropped = threading.Event()
        dropper = threading.Thread(
            target=lambda: (pairs.restart_schedule(), dropped.set()), daemon=True
        )
        dropper.start()
        finished = dropped.wait(20.0)
        if not finished:  # unstick the workers before failing
            first.cur_cache.set_exception(RuntimeError("test: never set"))
        release.set()
        assert finished, "drop() hung on a pair cancelled in the worker's window"
        assert first.result.cancelled() and first.cur_cache.cancelled()
        assert not pairs.dropped_errors  # a cancellation is no error
        for position, (rgb, stamp_ns) in enumerate(stream[5:], start=5):
            pairs.push(rgb, stamp_ns, position)
        while pairs.waiting:
            tag, answer = pairs.take_oldest()
            got.append((tag, None if answer is None else _summary(answer)))
    _assert_same_live(got, expected)


def _wait_for(condition, timeout_s: float = 30.0) -> bool:
    """Poll ``condition`` until it holds or ``timeout_s`` passes (a bound, not a timing)."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


def test_a_stuck_pair_raises_a_timeout_naming_it(model) -> None:
    release = threading.Event()

    class _Stuck(_WatchedNet):
        def pair_head(self, prev, cur, prev_cache, cur_cache):
            release.wait(30.0)
            return super().pair_head(prev, cur, prev_cache, cur_cache)

    stream = _stream(4)
    try:
        with PairsInFlight[int](_tracker(_Stuck(model)), 2, wait_s=0.2) as pairs:
            for position, (rgb, stamp_ns) in enumerate(stream[:3]):
                pairs.push(rgb, stamp_ns, position)
            assert pairs.take_oldest()[1].state is TrackState.INITIALIZED
            assert pairs.take_oldest()[1] is None
            with pytest.raises(PairTimeout, match=rf"0 -> {2 * PERIOD} ns not done within 0.2 s"):
                pairs.take_oldest()
            release.set()
    finally:
        release.set()


def test_a_dropped_pairs_error_is_counted_and_logged(model, caplog) -> None:
    """Review item 5: a pair that failed and was dropped by a restart is not lost."""

    class _Failing(_WatchedNet):
        def pair_head(self, prev, cur, prev_cache, cur_cache):
            raise RuntimeError("head failed on purpose")

    stream = _stream(4)
    with PairsInFlight[int](_tracker(_Failing(model)), 2) as pairs:
        for position, (rgb, stamp_ns) in enumerate(stream[:3]):
            pairs.push(rgb, stamp_ns, position)
        (pair,) = pairs._results.queue
        assert _wait_for(pair.result.done)
        with caplog.at_level("WARNING", logger="remote_core.pipeline"):
            pairs.restart_schedule()  # as a reset does: the failed pair is dropped
        assert pairs.dropped_errors == {"RuntimeError": 1}
        assert pairs.last_dropped_error == "RuntimeError: head failed on purpose"
        assert "head failed on purpose" in caplog.text and f"0 -> {2 * PERIOD} ns" in caplog.text


def test_only_a_frame_error_in_the_schedule_waits_for_the_tracker(model) -> None:
    """Review item 5: a frame that is no image raises at its turn (tested above); any other
    error of the schedule's push is raised by push itself, and the schedule starts over."""

    class _BrokenOnce(FrameCheck):
        broken = True

        def problem(self, image):
            if self.broken:
                self.broken = False
                raise RuntimeError("frame check failed on purpose")
            return super().problem(image)

    stream = _stream(10)
    expected = _one_by_one(_tracker(model), stream)
    tracker = _tracker(model)
    tracker.frame_check = _BrokenOnce()
    got = []
    with PairsInFlight[int](tracker, 2) as pairs:
        with pytest.raises(RuntimeError, match="frame check failed on purpose"):
            pairs.push(*stream[0], 0)
        for position, (rgb, stamp_ns) in enumerate(stream):
            pairs.push(rgb, stamp_ns, position)
            while pairs.must_take():
                tag, answer = pairs.take_oldest()
                got.append((tag, None if answer is None else _summary(answer)))
        while pairs.waiting:
            tag, answer = pairs.take_oldest()
            got.append((tag, None if answer is None else _summary(answer)))
    _assert_same_live(got, expected)


def test_each_frame_is_preprocessed_once(model, monkeypatch) -> None:
    """Review item 4: the tracker takes the schedule's network input for each frame."""
    calls = []
    real_prepare = tracker_module.prepare_frame

    def counted(*args, **kwargs):
        calls.append(threading.current_thread().name)
        return real_prepare(*args, **kwargs)

    monkeypatch.setattr(tracker_module, "prepare_frame", counted)
    stream = _stream()
    expected = _collect(_tracker(model), stream, workers=1)
    one_at_a_time = len(calls)
    assert one_at_a_time > len(expected) // 2
    calls.clear()
    _assert_same(_collect(_tracker(model), stream, workers=2), expected)
    assert len(calls) == one_at_a_time


def test_waiting_frames_are_bounded_by_max_frames(model) -> None:
    """Review item 4: the first pair is held back while the lens is covered (frames that make
    no pair); the caller's `must_take` keeps the waiting frames, and the pixels they hold,
    within ``max_frames``."""
    release = threading.Event()

    class _Held(_WatchedNet):
        def pair_head(self, prev, cur, prev_cache, cur_cache):
            release.wait(30.0)
            return super().pair_head(prev, cur, prev_cache, cur_cache)

    height, width = 240, 320
    native = height * width * 3
    frames = [synthetic_frame(i, height, width) for i in range(3)]
    frames += [np.zeros((height, width, 3), np.uint8)] * 60  # lens covered
    stream = [(rgb, i * PERIOD) for i, rgb in enumerate(frames)]
    expected = _one_by_one(_tracker(model), stream)
    most_waiting = most_bytes = 0
    got = []
    try:
        with PairsInFlight[int](_tracker(_Held(model)), 2) as pairs:
            for position, (rgb, stamp_ns) in enumerate(stream):
                pairs.push(rgb, stamp_ns, position)
                most_waiting = max(most_waiting, pairs.waiting)
                most_bytes = max(most_bytes, pairs.held_bytes())
                while pairs.must_take():
                    release.set()
                    tag, answer = pairs.take_oldest()
                    got.append((tag, None if answer is None else _summary(answer)))
            release.set()
            while pairs.waiting:
                tag, answer = pairs.take_oldest()
                got.append((tag, None if answer is None else _summary(answer)))
            max_frames = pairs.max_frames
    finally:
        release.set()
    _assert_same_live(got, expected)
    assert most_waiting == max_frames + 1 < len(stream)
    prepared = 3 * SIZE * SIZE * 4
    assert most_bytes <= (max_frames + 1) * (native + prepared)


@pytest.mark.parametrize("observed_ahead", [False, True], ids=["offline", "node-like"])
def test_pairs_in_flight_with_an_estimated_frame_period(model, observed_ahead: bool) -> None:
    """Review item 7: no fixed period (the node's default): the tracker and its schedule
    estimate it from the stamps. Node-like, every stamp is observed at receipt, ahead of the
    push, as the node's image callback does (`PairsInFlight.observe_stamp`)."""
    stream = _stream()

    def tracker(net) -> Tracker:
        return Tracker(net, frame_stride=STRIDE, precision="fp32")

    reference = tracker(model)
    expected = []
    for position, (rgb, stamp_ns) in enumerate(stream):
        if observed_ahead:
            reference.observe_stamp(stamp_ns)
        answer = reference.push(rgb, stamp_ns)
        expected.append((position, None if answer is None else _summary(answer)))
    assert reference.frame_period_ns == PERIOD
    states = {a[0] for _, a in expected if a is not None}
    assert {"initialized", "tracking", "reanchored"} <= states
    net = _WatchedNet(model)
    got = []
    with PairsInFlight[int](tracker(net), 2) as pairs:
        for position, (rgb, stamp_ns) in enumerate(stream):
            if observed_ahead:
                pairs.observe_stamp(stamp_ns)
            pairs.push(rgb, stamp_ns, position)
            while pairs.must_take():
                tag, answer = pairs.take_oldest()
                got.append((tag, None if answer is None else _summary(answer)))
        while pairs.waiting:
            tag, answer = pairs.take_oldest()
            got.append((tag, None if answer is None else _summary(answer)))
    _assert_same_live(got, expected)
    assert net.whole_pairs == 0 and len(net.head_threads) >= 10
