"""`remote adapt`: the checkpoint's FastFlowNet fine-tuned on TV-L1 labels of unlabelled video."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
import torch

from msg_bridge.bag import write_sequence
from remote_core.flow import TVL1Estimator
from remote_core.models import build_model, get_config
from remote_core.models.checkpoint import load_checkpoint, save_checkpoint
from remote_core.train.flow_cache import FlowCache
from remote_core.train.flow_training import PseudoLabelFlowPairs, held_out_split
from remote_core.train.recipe import flow_networks
from remote_ros.cli._sources import open_sources
from remote_ros.testing.ros_util import run_executable


def _remote(*args: str) -> subprocess.CompletedProcess[str]:
    return run_executable("remote", *args, timeout_s=240)


@pytest.fixture(scope="module")
def sim_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny simulated bag: 24 nasal frames at 48x40."""
    path = tmp_path_factory.mktemp("adapt") / "sim_bag"
    write_sequence(open_sources(["sim:3:24:nasal:48x40"])[0], path, progress=False)
    return path


def test_adapt_lowers_held_out_epe_keeps_the_best_epoch_and_records_it(
    tmp_path: Path, sim_bag: Path
) -> None:
    """Real training steps on the bag's first 80 %; the EPE against TV-L1 on the held-out last
    20 % falls, the epoch with the lowest held-out EPE is the one kept, only the flow network
    moves, and the flow metadata says so."""
    torch.manual_seed(0)
    model = build_model(get_config("remote-fc", input_size=(32, 32)))
    source = tmp_path / "tiny.pt"
    save_checkpoint(
        source,
        model,
        {"frame_stride": 2, "crop": "center", "flow_weights": "f.pt", "flow_net_frozen": True},
    )
    out = tmp_path / "adapted.pt"
    result = _remote(
        "adapt",
        str(sim_bag),
        "--checkpoint",
        str(source),
        "--out",
        str(out),
        "--epochs",
        "4",
        "--steps-per-epoch",
        "4",
        "--batch-size",
        "2",
        "--lr",
        "1e-3",
        "--cache",
        str(tmp_path / "cache"),
        "--no-progress",
    )
    assert result.returncode == 0, result.stderr
    assert "crop=center (checkpoint)" in result.stderr and f"wrote {out}" in result.stdout
    assert "17 training and 3 held-out pairs" in result.stderr
    adapted, metadata = load_checkpoint(out)
    info = metadata["adapted"]
    assert info["from"] == str(source) and info["epochs_completed"] == 4
    assert (info["train_pairs"], info["held_out_pairs"]) == (17, 3)
    by_epoch = info["held_out_epe_px_by_epoch"]
    before, after = info["held_out_epe_vs_tvl1_px_before"], info["held_out_epe_vs_tvl1_px_after"]
    assert after < before, info
    assert info["best_epoch"] == 1 + by_epoch.index(min(by_epoch))
    assert after == pytest.approx(min(by_epoch), abs=2e-4)
    assert metadata["flow_weights"] == str(out) and metadata["flow_net_frozen"] is False
    provenance = metadata["flow_provenance"]
    assert provenance["mode"] == "adapt" and provenance["epoch"] == info["best_epoch"]
    assert provenance["from"] == {"path": "f.pt"} and provenance["val_epe_px"] == after
    assert metadata["crop"] == "center" and metadata["frame_stride"] == 2
    # The random flow net starts far from the TV-L1 labels: held-out EPE must fall by 10 %.
    assert 0 < after < 0.9 * before, (before, after)
    assert f"{before:.3f} -> {after:.3f} px" in result.stdout
    start, end = model.state_dict(), adapted.state_dict()
    flow_keys = {
        f"{name}.{key}"
        for name, module in model.named_modules()
        if module in flow_networks(model)
        for key in module.state_dict()
    }
    assert flow_keys and any(not torch.equal(start[k], end[k]) for k in flow_keys)
    assert all(torch.equal(start[k], end[k]) for k in start if k not in flow_keys)
    assert (tmp_path / "cache").is_dir() and any((tmp_path / "cache").rglob("*"))


def test_held_out_split_keeps_the_tail_apart(tmp_path: Path) -> None:
    """No frame of a held-out pair is in a training pair; too short a video is refused."""
    sequences = open_sources(["sim:3:24:nasal:48x40"])
    teacher = FlowCache(tmp_path / "cache", TVL1Estimator(), {}, name="tvl1")
    pairs = PseudoLabelFlowPairs(sequences, teacher, 2, (32, 32))
    train, held_out = held_out_split(pairs, 0.2)
    train_frames = {f for i in train for f in pairs.pairs[i][1:]}
    held_frames = {f for i in held_out for f in pairs.pairs[i][1:]}
    assert max(train_frames) < min(held_frames) and len(held_out) == 3
    short = PseudoLabelFlowPairs(open_sources(["sim:3:4:nasal:48x40"]), teacher, 2, (32, 32))
    with pytest.raises(ValueError, match="leaves 0 training and 1 held-out pairs"):
        held_out_split(short, 0.2)


def test_adapt_refuses_a_config_without_a_flow_network(tmp_path) -> None:
    model = build_model(get_config("remote-SC", input_size=(32, 32)))
    source = tmp_path / "sc.pt"
    save_checkpoint(source, model, {})
    result = _remote(
        "adapt", "sim:3:9", "--checkpoint", str(source), "--out", str(tmp_path / "x.pt")
    )
    assert result.returncode == 2 and "no built-in FastFlowNet" in result.stderr
    assert not (tmp_path / "x.pt").exists()
