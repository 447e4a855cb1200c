"""`remote train` and `remote train-flow` through the command-line entry point, with errors.

In-process (``remote_ros.cli.main``) to spare a torch start-up per case; `test_train_ddp.py`
and `test_evaluate_cli.py` run the installed `remote` executable as a subprocess.
"""

from __future__ import annotations

import pytest
import torch

from remote_core.models.checkpoint import load_checkpoint
from remote_core.train.loop import training_provenance
from remote_ros.cli import build_parser

TINY = [
    "--config",
    "remote-fc",
    "--input-size",
    "32",
    "32",
    "--batch-size",
    "4",
    "--steps-per-epoch",
    "1",
    "--threads",
    "1",
    "--no-progress",
]


@pytest.fixture(autouse=True)
def restore_threads():
    """The commands set torch's thread count (--threads 1); put it back afterwards."""
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


def test_train_then_resume_extends_the_run(tmp_path, remote):
    out = tmp_path / "run"
    data = ["--data", "sim:41:13:colon:48x48", "--val", "sim:42:9:colon:48x48"]
    done = remote("train", *data, *TINY, "--epochs", "1", "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert "1 epochs" in done.stderr and (out / "best.pt").is_file()
    done = remote(
        "train",
        *data,
        "--resume",
        str(out / "last.pt"),
        "--epochs",
        "2",
        "--threads",
        "1",
        "--no-progress",
        "--out",
        str(out),
    )
    assert done.returncode == 0, done.stderr
    _, metadata = load_checkpoint(out / "last.pt")
    assert metadata["epochs_completed"] == 2
    assert metadata["train_config"]["steps_per_epoch"] == 1  # kept from the checkpoint
    assert len((out / "log.csv").read_text().splitlines()) == 3

    refused = remote("train", *data, "--resume", str(out / "best.pt"), "--out", str(out))
    assert refused.returncode == 2 and "last.pt" in refused.stderr


def test_a_run_with_a_keyframe_rule_trains_on_its_spacings_and_records_it(tmp_path, remote):
    out = tmp_path / "ruled"
    data = ["--data", "sim:41:13:colon:48x48", "--val", "sim:42:13:colon:48x48"]
    rule = ["--keyframe-motion-px", "1.5", "--keyframe-max-span", "8"]
    done = remote("train", *data, *TINY, *rule, "--epochs", "1", "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert "14 training pairs" in done.stderr  # 9 at 4 frames, 5 at 8
    _, metadata = load_checkpoint(out / "best.pt")
    assert (metadata["keyframe_motion_px"], metadata["keyframe_max_span"]) == (1.5, 8)
    assert metadata["train_config"]["keyframe_motion_px"] == 1.5
    refused = remote("train", *data, *TINY, "--keyframe-motion-px", "1", "--keyframe-max-span",
                     "2", "--out", str(tmp_path / "bad"))  # fmt: skip
    assert refused.returncode == 2
    assert "keyframe_max_span must be >= frame_stride 4, got 2" in refused.stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--data", "no/such/folder"], "no such file"),
        (["--data", "sim:1:x"], "sim"),
        (["--data", "sim:1:5:colon:48x48", "--frame-stride", "8"], "no pair at stride 8"),
        (["--data", "sim:1:9:colon:48x48", "--config", "no-such-config"], "no-such-config"),
    ],
)
def test_train_reports_bad_input_in_one_line(tmp_path, remote, args, message):
    done = remote("train", *args, "--out", str(tmp_path / "o"), "--threads", "1")
    assert done.returncode == 2, done.stderr
    assert message in done.stderr


def test_train_flow_pretrain_writes_weights_train_accepts(tmp_path, remote):
    flow_out = tmp_path / "flow"
    done = remote(
        "train-flow",
        "--mode",
        "pretrain",
        "--data",
        "sim:43:9:colon:64x64",
        "--val",
        "sim:44:9:colon:64x64",
        "--input-size",
        "32",
        "32",
        "--epochs",
        "1",
        "--batch-size",
        "2",
        "--steps-per-epoch",
        "2",
        "--threads",
        "1",
        "--no-progress",
        "--out",
        str(flow_out),
    )
    assert done.returncode == 0, done.stderr
    assert (flow_out / "flow_best.pt").is_file()
    done = remote(
        "train",
        "--data",
        "sim:43:9:colon:64x64",
        *TINY,
        "--epochs",
        "1",
        "--flow-weights",
        str(flow_out / "flow_best.pt"),
        "--out",
        str(tmp_path / "r"),
    )
    assert done.returncode == 0, done.stderr
    assert "loaded 104" in done.stderr and "random initialisation" not in done.stderr
    _model, metadata = load_checkpoint(tmp_path / "r" / "last.pt")
    flow = metadata["flow_provenance"]
    assert flow["path"] == str(flow_out / "flow_best.pt") and len(flow["sha256"]) == 64
    assert (flow["mode"], flow["data_seeds"], flow["val_seeds"]) == ("pretrain", [43], [44])
    assert flow["epoch"] == 1 and flow["val_epe_px"] > 0
    flow_metadata = torch.load(flow_out / "flow_best.pt", weights_only=True)["metadata"]
    assert flow["val_epe_px"] == flow_metadata["history"][-1]["val_epe_px"]
    assert training_provenance(metadata)["flow_provenance"] == flow


def _flow_state(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v for k, v in model.state_dict().items() if k.startswith("flow")}


def test_init_starts_a_new_run_from_a_checkpoints_weights(tmp_path, remote):
    data = ["--data", "sim:44:9:colon:48x48"]
    first = remote(
        "train", *data, *TINY, "--epochs", "1", "--train-flow-net", "--out", str(tmp_path / "a")
    )
    assert first.returncode == 0, first.stderr
    trained, _ = load_checkpoint(tmp_path / "a" / "last.pt")
    fresh = remote("train", *data, *TINY, "--epochs", "1", "--out", str(tmp_path / "fresh"))
    assert fresh.returncode == 0, fresh.stderr
    assert "random initialisation" in fresh.stderr  # frozen flow net with no weights: warned
    untrained, _ = load_checkpoint(tmp_path / "fresh" / "last.pt")

    tail = TINY[5:]  # batch size, steps, threads, progress: no --config / --input-size
    done = remote(
        "train",
        *data,
        "--init",
        str(tmp_path / "a" / "last.pt"),
        *tail,
        "--epochs",
        "1",
        "--out",
        str(tmp_path / "b"),
    )
    assert done.returncode == 0, done.stderr
    model, metadata = load_checkpoint(tmp_path / "b" / "last.pt")
    assert metadata["init"] == str(tmp_path / "a" / "last.pt")
    assert metadata["epochs_completed"] == 1
    # How the init checkpoint was made travels with the new one (a chain of runs keeps seeds).
    _, first = load_checkpoint(tmp_path / "a" / "last.pt")
    lineage = metadata["init_provenance"]
    assert lineage["data"] == first["data"] and lineage["wall_time_s"] == first["wall_time_s"]
    assert lineage["train_config"] == first["train_config"] and lineage["init"] is None
    assert "resume" not in lineage and first["init_provenance"] is None
    assert model.config.name == "remote-fc" and tuple(model.config.input_size) == (32, 32)
    # The flow net is frozen in the new run, so it still holds the first run's trained weights,
    # which differ from a fresh initialisation with the same seed.
    flow, expected, initial = _flow_state(model), _flow_state(trained), _flow_state(untrained)
    assert flow and all(torch.equal(flow[k], expected[k]) for k in flow)
    assert any(not torch.equal(expected[k], initial[k]) for k in expected)


@pytest.mark.parametrize(
    ("extra", "message"),
    [(["--resume", "x.pt"], "give one of them"), (["--config", "remote"], "drop --config")],
)
def test_init_refuses_conflicting_options(tmp_path, remote, extra, message):
    done = remote(
        "train",
        "--data",
        "sim:1:9:colon:48x48",
        "--init",
        "x.pt",
        *extra,
        "--out",
        str(tmp_path / "o"),
        "--threads",
        "1",
    )
    assert done.returncode == 2 and message in done.stderr, done.stderr


@pytest.mark.parametrize("command", ["train", "train-flow", "evaluate", "bench"])
def test_frame_stride_is_one_flag_with_its_earlier_spelling(command: str) -> None:
    parser = build_parser()
    required = {
        "train": ["--data", "d"],
        "train-flow": ["--mode", "pretrain", "--data", "d"],
        "evaluate": ["b"],
        "bench": [],
    }[command]
    for flag in ("--frame-stride", "--stride"):
        args = parser.parse_args([command, *required, flag, "3"])
        assert args.frame_stride == 3 and not hasattr(args, "stride")
    with pytest.raises(SystemExit):
        parser.parse_args([command, *required, "--frame-stride", "0"])
