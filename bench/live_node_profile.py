"""tracker_node with a profiler inside its process: where the live node's time goes.

    python bench/live_node_profile.py --out FILE.json -- --ros-args -p NAME:=VALUE ...

Runs the node (``remote_ros.tracker_node.main``) in this process with a sampler. SIGUSR1
starts a window, SIGUSR2 ends it and writes ``--out`` (``bench/live_node_rate.py --profile``
sends both around its timed run). In the window:

* every thread's CPU time from ``/proc/self/task/<tid>/stat`` (user + system), the Python threads
  by name (the executor's main thread, the worker that takes frames from the slot, the pair
  threads) and the rest together (native engine pools: ONNX Runtime's or OpenMP's);
* every ``SAMPLE_PERIOD_S`` each Python thread's stack (``sys._current_frames``); a sample whose
  innermost frame waits (a lock, a condition, the rclpy wait set, a sleep) is idle, the others
  go to the first *part* their stack meets from the innermost frame out (`PARTS`: the engine's
  call, decoding, preprocessing, publishing, rclpy, ...).

The JSON has the window, the process's CPU seconds, per thread its CPU seconds and busy share
of its samples by part, and the busy parts over all threads. Shares are meaningful on a loaded
machine (they are of this process's own time); rates are not. No py-spy needed (it cannot read
this sandbox's processes).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from collections import Counter, defaultdict
from pathlib import Path
from types import FrameType

SAMPLE_PERIOD_S = 0.01
STACK_DEPTH = 4
TOP_STACKS = 6
PARTS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("engine call (ONNX Runtime run)", ("onnx_backend.py",)),
    ("engine call (torch)", ("torch/nn/", "remote_core/models/")),
    ("decode (msg_bridge/image.py)", ("msg_bridge/image.py",)),
    ("preprocess (remote_core/frames.py)", ("remote_core/frames.py",)),
    ("publish outputs (node_outputs, tf)", ("node_outputs.py", "node_tf.py", "rclpy/publisher.py")),
    ("diagnostics", ("node_diagnostics.py",)),
    ("pipeline bookkeeping (pipeline.py)", ("remote_core/pipeline.py",)),
    ("tracker bookkeeping (tracker.py, stamps)", ("remote_core/tracker.py", "stamps.py")),
    ("image callback (tracker_node._on_image)", ("_on_image",)),
    ("rclpy executor (take, dispatch)", ("rclpy/",)),
)
"""(part, substrings of ``file:function`` that put a busy sample there), innermost first."""
IDLE_CALLS = frozenset(
    {"wait", "_wait_for_tstate_lock", "acquire", "sleep", "select", "poll", "get", "_worker"}
)
"""Innermost functions that are a thread waiting, not working."""
IDLE_FRAMES = ("_wait_for_ready_callbacks", "wait_for_ready_callbacks", "node_worker.py:take")


def _stack(frame: FrameType | None) -> list[str]:
    """``file:function`` from the innermost frame out."""
    names = []
    while frame is not None:
        code = frame.f_code
        names.append(f"{code.co_filename}:{code.co_name}")
        frame = frame.f_back
    return names


def _short(frame: str) -> str:
    """``file:function`` with only the file's name."""
    path, _, function = frame.rpartition(":")
    return f"{Path(path).name}:{function}"


def part_of(stack: list[str]) -> str | None:
    """The part of a sample (innermost first), None when the thread is waiting."""
    if not stack:
        return None
    innermost = stack[0].rsplit(":", 1)[-1]
    if innermost in IDLE_CALLS or any(key in stack[0] for key in IDLE_FRAMES):
        return None
    for name in stack:
        for part, keys in PARTS:
            if any(key in name for key in keys):
                return part
    return "other python"


def thread_cpu_s() -> dict[int, float]:
    """CPU seconds (user + system) of each of this process's threads, by native id."""
    ticks = os.sysconf("SC_CLK_TCK")
    times = {}
    for task in Path("/proc/self/task").iterdir():
        try:
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        times[int(task.name)] = (int(fields[11]) + int(fields[12])) / ticks
    return times


class Sampler:
    """The window's thread CPU times and stack samples (module doc)."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.active = threading.Event()
        self.samples: dict[str, Counter[str]] = defaultdict(Counter)
        self.stacks: dict[str, Counter[str]] = defaultdict(Counter)
        """Per thread, the innermost STACK_DEPTH frames of its samples."""
        self._lock = threading.Lock()
        self._start_cpu: dict[int, float] = {}
        self._started = 0.0
        self._thread = threading.Thread(target=self._run, name="profiler", daemon=True)
        self._thread.start()

    def begin(self, *_args: object) -> None:
        with self._lock:
            self.samples.clear()
            self.stacks.clear()
        self._start_cpu = thread_cpu_s()
        self._started = time.monotonic()
        self.active.set()

    def end(self, *_args: object) -> None:
        with self._lock:
            self.active.clear()
            self._write()

    def _write(self) -> None:
        window = time.monotonic() - self._started
        cpu = thread_cpu_s()
        names = {t.native_id: t.name for t in threading.enumerate()}
        per_thread: dict[str, float] = Counter()
        for tid, seconds in cpu.items():
            spent = seconds - self._start_cpu.get(tid, 0.0)
            per_thread[names.get(tid, "native threads (engine pools)")] += spent
        busy = Counter()
        threads = {}
        for name, counts in self.samples.items():
            total = sum(counts.values())
            working = {part: n for part, n in counts.items() if part != "idle"}
            busy.update(working)
            threads[name] = {
                "cpu_s": round(per_thread.get(name, 0.0), 3),
                "samples": total,
                "busy_share": round(sum(working.values()) / total, 3) if total else 0.0,
                "parts": {p: round(n / total, 3) for p, n in Counter(working).most_common()},
                "top_stacks": {
                    s: round(n / total, 3) for s, n in self.stacks[name].most_common(TOP_STACKS)
                },
            }
        for name, seconds in per_thread.items():
            threads.setdefault(name, {"cpu_s": round(seconds, 3)})
        all_busy = sum(busy.values())
        report = {
            "window_s": round(window, 3),
            "process_cpu_s": round(sum(per_thread.values()), 3),
            "threads": threads,
            "busy_parts": {p: round(n / all_busy, 3) for p, n in busy.most_common()}
            if all_busy
            else {},
        }
        self.out.write_text(json.dumps(report, indent=2) + "\n")

    def _run(self) -> None:
        me = threading.get_ident()
        while True:
            self.active.wait()
            with self._lock:
                if self.active.is_set():
                    self._sample(me)
            time.sleep(SAMPLE_PERIOD_S)

    def _sample(self, me: int) -> None:
        names = {t.ident: t.name for t in threading.enumerate()}
        for ident, frame in sys._current_frames().items():
            if ident != me:
                stack = _stack(frame)
                name = names.get(ident, str(ident))
                self.samples[name][part_of(stack) or "idle"] += 1
                self.stacks[name][" < ".join(_short(f) for f in stack[:STACK_DEPTH])] += 1


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("node_args", nargs=argparse.REMAINDER)
    options = parser.parse_args()
    sampler = Sampler(options.out)
    signal.signal(signal.SIGUSR1, sampler.begin)
    signal.signal(signal.SIGUSR2, sampler.end)
    from remote_ros.tracker_node import main as node_main

    args = options.node_args[1:] if options.node_args[:1] == ["--"] else options.node_args
    return node_main(["tracker_node", *args])


if __name__ == "__main__":
    raise SystemExit(main())
