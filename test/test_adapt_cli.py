"""`remote adapt`: the checkpoint's FastFlowNet fine-tuned on TV-L1 labels of unlabelled video."""

from __future__ import annotations

import subprocess

import torch

from remote_core.models import build_model, get_config
from remote_core.models.checkpoint import load_checkpoint, save_checkpoint
from remote_core.train.recipe import flow_networks
from remote_ros.testing.ros_util import run_executable


def _remote(*args: str) -> subprocess.CompletedProcess[str]:
    return run_executable("remote", *args, timeout_s=240)


def test_adapt_moves_only_the_flow_network_and_records_it(tmp_path) -> None:
    torch.manual_seed(0)
    model = build_model(get_config("remote-fc", input_size=(32, 32)))
    source = tmp_path / "tiny.pt"
    save_checkpoint(source, model, {"frame_stride": 2, "crop": "center"})
    out = tmp_path / "adapted.pt"
    result = _remote(
        "adapt",
        "sim:3:9:nasal:48x40",
        "--checkpoint",
        str(source),
        "--out",
        str(out),
        "--epochs",
        "2",
        "--steps-per-epoch",
        "2",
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
    adapted, metadata = load_checkpoint(out)
    info = metadata["adapted"]
    assert info["from"] == str(source) and info["pairs"] == 7 and info["epochs_completed"] == 2
    assert metadata["crop"] == "center" and metadata["frame_stride"] == 2
    # The fine-tuning must lower the error against the TV-L1 labels it trains on (the random
    # flow net starts far from them), as reported on stdout and recorded in the checkpoint.
    before_px, after_px = info["epe_vs_tvl1_px_before"], info["epe_vs_tvl1_px_after"]
    assert 0 < after_px < 0.9 * before_px, (before_px, after_px)
    assert f"{before_px:.3f} -> {after_px:.3f} px" in result.stdout
    before, after = model.state_dict(), adapted.state_dict()
    flow_keys = {
        f"{name}.{key}"
        for name, module in model.named_modules()
        if module in flow_networks(model)
        for key in module.state_dict()
    }
    assert flow_keys and any(not torch.equal(before[k], after[k]) for k in flow_keys)
    assert all(torch.equal(before[k], after[k]) for k in before if k not in flow_keys)
    assert (tmp_path / "cache").is_dir() and any((tmp_path / "cache").rglob("*"))


def test_adapt_refuses_a_config_without_a_flow_network(tmp_path) -> None:
    model = build_model(get_config("remote-SC", input_size=(32, 32)))
    source = tmp_path / "sc.pt"
    save_checkpoint(source, model, {})
    result = _remote(
        "adapt", "sim:3:9", "--checkpoint", str(source), "--out", str(tmp_path / "x.pt")
    )
    assert result.returncode == 2 and "no built-in FastFlowNet" in result.stderr
    assert not (tmp_path / "x.pt").exists()
