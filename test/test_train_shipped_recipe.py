"""bench/train_shipped.sh: its order, its chaining and its arguments, from the dry run.

The recipe takes hours, so it is checked from ``--dry-run``: every command must parse with the
parser of the tool it calls, every step must read only what an earlier step wrote (or the git
history), and the data, validation, loop settings and calibration data must be those the
shipped file's metadata records, stage by stage.
"""

from __future__ import annotations

import importlib.util
import shlex
import subprocess
from pathlib import Path

import pytest

from remote_core.models.checkpoint import load_checkpoint
from remote_core.train.provenance import sim_seeds
from remote_ros.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "bench" / "train_shipped.sh"
SHIPPED = "remote_ros/data/remote_sim.pt"


def _dry_run(*steps: str) -> list[list[str]]:
    done = subprocess.run(
        ["bash", str(SCRIPT), "--dry-run", *steps],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    return [shlex.split(line) for line in done.stdout.splitlines() if line.strip()]


def _bench_module(script: str):
    spec = importlib.util.spec_from_file_location(Path(script).stem, ROOT / script)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _bench_parser(script: str):
    return _bench_module(script).build_parser()


def flow_provenance_script():
    return _bench_module("bench/flow_provenance.py")


def _parsed(argv: list[str]):
    """(tool, the namespace its own parser gives, paths read, paths written)."""
    if argv[0] == "remote":
        args = build_parser().parse_args(argv[1:])
        tool = argv[1]
        out = Path(args.out)
        if tool == "train-flow":
            return tool, args, [], [out / "flow_best.pt", out / "flow_last.pt"]
        reads = [Path(p) for p in (args.init, args.flow_weights) if p]
        return tool, args, reads, [out / "best.pt", out / "last.pt"]
    if argv[0] == "python":
        args = _bench_parser(argv[1]).parse_args(argv[2:])
        inputs = (args.source, getattr(args, "pair_error", None))
        inputs += (getattr(args, "covariance_calibration", None),)
        reads = [Path(p) for p in inputs if p]
        return argv[1], args, reads, [Path(args.target)]
    if argv[0] == "git" and argv[1] == "show":
        assert argv[3] == ">" and len(argv) == 5, argv
        return "git show", argv[2], [], [Path(argv[4])]
    assert argv[:2] == ["mkdir", "-p"], argv
    return "mkdir", None, [], []


@pytest.fixture(scope="module")
def commands() -> list[tuple[str, object, list[Path], list[Path]]]:
    return [_parsed(argv) for argv in _dry_run()]


def test_every_step_reads_only_what_an_earlier_step_wrote(commands) -> None:
    written: set[Path] = set()
    for tool, args, reads, writes in commands:
        for path in reads:
            assert path in written, f"{tool} reads {path}, which no earlier step writes"
            assert path != Path(SHIPPED), f"{tool} reads the shipped file"
        if tool == "git show":
            revision, path = str(args).split(":", 1)
            assert path == SHIPPED
            found = subprocess.run(
                ["git", "-C", str(ROOT), "cat-file", "-e", f"{revision}:{path}"], check=False
            )
            assert found.returncode == 0, f"{revision}:{path} is not in the git history"
        written.update(writes)
    assert commands[-1][0] == "bench/ship_checkpoint.py" and commands[-1][3] == [Path(SHIPPED)]
    tools = [tool for tool, *_ in commands]
    assert tools.count("bench/calibrate_output.py") == 2
    assert tools.count("bench/ship_checkpoint.py") == 2


def test_the_commands_give_the_shipped_files_recorded_recipe(commands) -> None:
    """pose, more and colon give the data, validation and loop settings recorded at each
    stage of the shipped file's metadata; both calibrations the data recorded for them."""
    _model, metadata = load_checkpoint(ROOT / SHIPPED)
    stages = [metadata, metadata["init_provenance"], metadata["init_provenance"]["init_provenance"]]
    trains = [args for tool, args, *_ in commands if tool == "train"]
    calibrations = [args for tool, args, *_ in commands if tool == "bench/calibrate_output.py"]
    assert len(trains) == 3
    for args, recorded in zip(reversed(trains), stages, strict=True):
        config = recorded["train_config"]
        assert list(args.data) == recorded["data"] and list(args.val) == recorded["val"]
        assert (args.lr, args.batch_size, args.steps_per_epoch, args.epochs) == (
            config["lr"],
            config["batch_size"],
            config["steps_per_epoch"],
            config["epochs"],
        )
        assert args.time_limit_min * 60 == config["time_limit_s"]
        assert tuple(args.loss_init) == (config["loss_init_s_t"], config["loss_init_s_q"])
    for args, recorded in zip(reversed(calibrations), stages[:2], strict=True):
        assert list(args.data) == recorded["output_calibration"]["data"]
    (pair_error,) = [args for tool, args, *_ in commands if tool == "bench/fit_pair_error.py"]

    def specs(frames: int) -> str:
        return " ".join(f"sim:{s}:{frames}:nasal:160x160:random" for s in pair_error.seeds)

    source = metadata["pair_error"]["source"]
    rule = f"keyframe_motion_px {pair_error.keyframe_motion_px}, keyframe_max_span "
    rule += f"{pair_error.keyframe_max_span}"
    assert source.endswith(
        f"{specs(pair_error.frames)}; longer spans with {rule}: {specs(pair_error.rule_frames)}"
    )
    ship = commands[-1][1]
    assert (metadata["keyframe_motion_px"], metadata["keyframe_max_span"]) == (
        ship.keyframe_motion_px,
        ship.keyframe_max_span,
    )
    (covariance,) = [args for tool, args, *_ in commands if tool == "bench/fit_covariance.py"]
    assert (covariance.keyframe_motion_px, covariance.keyframe_max_span) == (
        ship.keyframe_motion_px,
        ship.keyframe_max_span,
    )
    assert covariance.pair_error == ship.pair_error
    assert ship.covariance_calibration == covariance.target
    source = metadata["covariance_calibration"]["source"]
    specs = " ".join(f"sim:{s}:{covariance.frames}:nasal:160x160:random" for s in covariance.seeds)
    assert source.endswith(f"pair error {covariance.pair_error}: {specs}"), source
    assert trains[0].flow_weights == stages[2]["flow_weights"]


def test_the_shipped_flow_provenance_is_the_recipes_flow_step(commands) -> None:
    """The shipped file's ``flow_provenance`` (written by bench/flow_provenance.py, its flow file
    being gone) names the flow step's data and validation seeds, input size, stride and
    settings, and the file the pose steps read; its EPE is a measured, finite figure."""
    _model, metadata = load_checkpoint(ROOT / SHIPPED)
    record = metadata["flow_provenance"]
    (flow,) = [args for tool, args, *_ in commands if tool == "train-flow"]
    assert record["data_seeds"] == sim_seeds(flow.data) and record["data"] == list(flow.data)
    assert record["val_seeds"] == sim_seeds(flow.val) and record["val"] == list(flow.val)
    assert record["mode"] == flow.mode and record["input_size"] == list(flow.input_size)
    assert record["frame_stride"] == flow.frame_stride
    settings = record["flow_train_config"]
    assert (settings["lr"], settings["batch_size"], settings["time_limit_min"]) == (
        flow.lr,
        flow.batch_size,
        flow.time_limit,
    )
    assert record["path"] == str(Path(flow.out) / "flow_best.pt") == metadata["flow_weights"]
    assert 0.0 < record["val_epe_px"] < 50.0 and record["val_pairs"] > 0
    assert flow_provenance_script().recipe_flow_arguments() == flow


def test_named_steps_run_alone_and_an_unknown_step_runs_nothing() -> None:
    only = _dry_run("more-calibrate", "more-ship")
    assert [argv[1] for argv in only] == ["bench/calibrate_output.py", "bench/ship_checkpoint.py"]
    done = subprocess.run(
        ["bash", str(SCRIPT), "--dry-run", "pose", "bogus"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 2 and done.stdout == "" and "unknown step bogus" in done.stderr
