"""Turn a training checkpoint into the shipped one: no optimiser state, float16 weights.

    python bench/ship_checkpoint.py runs/ship/best.pt remote_ros/data/remote_sim.pt \
        --note "see docs/results.md"

The model config and the training metadata are kept (minus ``resume``, the optimiser /
scheduler state that only ``--resume`` needs); ``shipped_from`` records the source file. A
checkpoint trained before `remote train` recorded its training cameras gets ``intrinsics`` here
when all its data are ``sim:`` specs (their intrinsics follow from the spec alone), and
``init_provenance`` (how its ``--init`` checkpoint was made, stage by stage) from the init files
when it was trained before `remote train` recorded that, and ``flow_provenance`` (the flow
network's own data seeds, epoch and EPE) from its ``flow_weights`` file when that is here and
the run did not record it, and ``pair_error`` (the network's measured per-pair error, the
fusion filter's floor) from ``--pair-error FILE`` (bench/fit_pair_error.py's JSON), and
``covariance_calibration`` (the fused covariance's variance scale and correlation time) from
``--covariance-calibration FILE`` (bench/fit_covariance.py's JSON), and the keyframe rule it is
tracked with from ``--keyframe-motion-px PX --keyframe-max-span K`` (`remote_core.keyframes`).
Weights are stored as float16 (restored to float32 on load), which halves the file.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from remote_core.covariance_calibration import METADATA_KEY as CALIBRATION_KEY
from remote_core.covariance_calibration import CovarianceCalibration
from remote_core.keyframes import KeyframeRule
from remote_core.models.checkpoint import load_checkpoint, save_checkpoint
from remote_core.pair_error import METADATA_KEY as PAIR_ERROR_KEY
from remote_core.pair_error import PairError
from remote_core.train.intrinsics import cropped_camera
from remote_core.train.loop import training_provenance
from remote_core.train.provenance import flow_provenance
from remote_core.train.sources import SIM_PREFIX, sim_config

SIZE_LIMIT_BYTES = 32 * 1024 * 1024


def init_provenance(init: str | None, depth: int = 8) -> dict | None:
    """`training_provenance` of the ``--init`` checkpoint file, following its own inits while
    the files are here (for runs trained before `remote train` recorded it); None when gone."""
    if not init or depth == 0 or not Path(init).is_file():
        return None
    _model, metadata = load_checkpoint(init)
    provenance = training_provenance(metadata)
    if "init_provenance" not in provenance:
        provenance["init_provenance"] = init_provenance(metadata.get("init"), depth - 1)
    return provenance


def build_parser() -> argparse.ArgumentParser:
    """This script's command line (bench/train_shipped.sh --dry-run is checked against it)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", help="a best.pt / last.pt from `remote train`")
    parser.add_argument("target", help="where to write the shipped checkpoint")
    parser.add_argument("--note", default="", help="free text stored as metadata['note']")
    parser.add_argument(
        "--pair-error",
        metavar="JSON",
        help="bench/fit_pair_error.py's JSON: stored as metadata['pair_error']",
    )
    parser.add_argument(
        "--covariance-calibration",
        metavar="JSON",
        help="bench/fit_covariance.py's JSON: stored as metadata['covariance_calibration']",
    )
    parser.add_argument(
        "--keyframe-motion-px",
        type=float,
        metavar="PX",
        help="the keyframe rule the file is tracked with (remote_core.keyframes): stored as "
        "metadata['keyframe_motion_px']",
    )
    parser.add_argument(
        "--keyframe-max-span",
        type=int,
        metavar="K",
        help="with --keyframe-motion-px: stored as metadata['keyframe_max_span']",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    model, metadata = load_checkpoint(args.source)
    metadata.pop("resume", None)
    metadata["shipped_from"] = str(args.source)
    if "init_provenance" not in metadata:
        metadata["init_provenance"] = init_provenance(metadata.get("init"))
    flow_weights = metadata.get("flow_weights")
    if metadata.get("flow_provenance") is None and flow_weights and Path(flow_weights).is_file():
        metadata["flow_provenance"] = flow_provenance(flow_weights)
    data = metadata.get("data") or []
    if "intrinsics" not in metadata and data and all(d.startswith(SIM_PREFIX) for d in data):
        cameras = []
        for spec in data:
            config = sim_config(spec)
            camera = cropped_camera(
                config.intrinsics(), config.width, config.height, metadata.get("crop")
            )
            if camera not in cameras:
                cameras.append(camera)
        metadata["intrinsics"] = cameras
    if args.note:
        metadata["note"] = args.note
    if args.pair_error:
        with open(args.pair_error) as handle:
            entry = json.load(handle).get(PAIR_ERROR_KEY)
        metadata[PAIR_ERROR_KEY] = PairError.from_metadata(entry).to_metadata()
    if args.covariance_calibration:
        with open(args.covariance_calibration) as handle:
            entry = json.load(handle).get(CALIBRATION_KEY)
        metadata[CALIBRATION_KEY] = CovarianceCalibration.from_metadata(entry).to_metadata()
    if args.keyframe_motion_px is not None:
        rule = KeyframeRule(
            metadata.get("frame_stride", 4), args.keyframe_motion_px, args.keyframe_max_span or 16
        )
        metadata["keyframe_motion_px"] = rule.motion_px
        metadata["keyframe_max_span"] = rule.max_span
    path = save_checkpoint(args.target, model, metadata, half=True)
    size = Path(path).stat().st_size
    print(
        f"wrote {path}: {size / 1e6:.1f} MB ({model.config.name}, "
        f"{metadata.get('epochs_completed')} epochs)"
    )
    if size > SIZE_LIMIT_BYTES:
        print(f"warning: {path} is larger than {SIZE_LIMIT_BYTES} bytes", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
