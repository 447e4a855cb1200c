"""The node test harness pins what the tests do not care about: the node's defaults (backend
auto, the free cores) would build an ONNX Runtime int8 network in every node test."""

from __future__ import annotations

from pathlib import Path

from remote_ros.node_params import PARAMETERS
from remote_ros.testing.node_harness import HARNESS_PARAMETERS, tracker_node_args


def _params(args: list[str]) -> dict[str, str]:
    given = [args[i + 1] for i, arg in enumerate(args) if arg == "-p"]
    return dict(param.split(":=", 1) for param in given)


def test_the_harness_runs_torch_unless_a_test_asks_for_another_backend() -> None:
    defaults = {spec.name: spec.default for spec in PARAMETERS}
    assert defaults["backend"] == "auto"  # what a user gets, and what the harness overrides
    params = _params(tracker_node_args(Path("c.pt")))
    assert params["backend"] == "torch" and params["checkpoint"] == "c.pt"
    assert params == {"checkpoint": "c.pt"} | HARNESS_PARAMETERS
    chosen = _params(tracker_node_args(Path("c.pt"), "backend:=auto", "pair_workers:=1"))
    assert (chosen["backend"], chosen["pair_workers"]) == ("auto", "1")
    args = tracker_node_args(Path("c.pt"), "backend:=auto")
    assert args.count("backend:=auto") == 1 and "backend:=torch" not in args
