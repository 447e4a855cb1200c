"""Pair sampling (stride, validity), targets, augmentation and preprocessing of PairDataset."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from remote_core.frames import prepare_frame
from remote_core.geometry import make_pose, quat_to_rot, relative_pose, vec_to_pose
from remote_core.train.augment import ColorJitter, JitterParams, apply_jitter
from remote_core.train.pairs import PairDataset, valid_pairs
from remote_core.train.sources import InMemorySequence, parse_sim_spec


def _trajectory(n: int, rng: np.random.Generator) -> np.ndarray:
    poses = [np.eye(4)]
    for _ in range(n - 1):
        q = np.concatenate([[1.0], rng.normal(0, 0.02, 3)])
        step = make_pose(quat_to_rot(q / np.linalg.norm(q)), rng.normal(0, 0.003, 3))
        poses.append(poses[-1] @ step)
    return np.stack(poses)


def _sequence(n: int = 20, size: int = 32, valid=None, seed: int = 0) -> InMemorySequence:
    rng = np.random.default_rng(seed)
    frames = rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8)
    return InMemorySequence(
        name=f"toy{seed}",
        frames=list(frames),
        stamps_ns=np.arange(n, dtype=np.int64) * 33_333_333,
        poses=_trajectory(n, rng),
        valid=valid,
    )


def test_valid_pairs_respects_stride_and_validity():
    valid = np.ones(12, dtype=bool)
    valid[5] = False
    pairs = valid_pairs(valid, frame_stride=4)
    assert all(cur - prev == 4 for prev, cur in pairs)
    assert (1, 5) not in pairs and (5, 9) not in pairs
    assert [c for _, c in pairs] == [4, 6, 7, 8, 10, 11]
    assert valid_pairs(np.ones(13, dtype=bool), frame_stride=4, step=4) == [(0, 4), (4, 8), (8, 12)]
    with pytest.raises(ValueError, match="stride"):
        valid_pairs(valid, frame_stride=0)


def test_dataset_targets_are_relative_poses():
    valid = np.ones(20, dtype=bool)
    valid[[3, 10]] = False
    seq = _sequence(valid=valid)
    data = PairDataset([seq, _sequence(seed=1)], frame_stride=4, input_size=(16, 16))
    assert len(data) == len(valid_pairs(valid, 4)) + len(valid_pairs(np.ones(20, bool), 4))
    for index in (0, len(data) // 2, len(data) - 1):
        item = data[index]
        s, prev, cur = int(item["seq"]), int(item["prev_index"]), int(item["cur_index"])
        assert cur - prev == 4
        assert data.sequences[s].valid[prev] and data.sequences[s].valid[cur]
        expected = relative_pose(data.sequences[s].poses[prev], data.sequences[s].poses[cur])
        np.testing.assert_allclose(
            vec_to_pose(item["target"].double().numpy()), expected, atol=1e-6
        )
        assert item["target"][3] >= 0
        assert item["prev"].shape == (3, 16, 16) and item["prev"].dtype == torch.float32
        assert float(item["cur"].min()) >= 0.0 and float(item["cur"].max()) <= 1.0


def test_dataset_samples_every_spacing_a_keyframe_rule_pairs():
    from remote_core.keyframes import KeyframeRule

    spans = KeyframeRule(4, 1.5, 12).training_spans()
    assert spans == (4, 8, 12) and KeyframeRule(4).training_spans() == (4,)
    seq = _sequence(n=20)
    data = PairDataset([seq], frame_stride=4, input_size=(16, 16), spans=spans)
    gaps = sorted({p.cur - p.prev for p in data.pairs})
    assert gaps == [4, 8, 12] and len(data) == (20 - 4) + (20 - 8) + (20 - 12)
    item = data[len(data) - 1]
    prev, cur = int(item["prev_index"]), int(item["cur_index"])
    assert cur - prev == 12
    expected = relative_pose(seq.poses[prev], seq.poses[cur])
    np.testing.assert_allclose(vec_to_pose(item["target"].double().numpy()), expected, atol=1e-6)
    with pytest.raises(ValueError, match="no pair at stride 24, 28"):
        PairDataset([seq], frame_stride=4, input_size=(16, 16), spans=(24, 28))


def test_dataset_without_any_valid_pair_names_the_sequences():
    seq = _sequence(n=6, valid=np.array([1, 0, 1, 0, 1, 0], dtype=bool))
    with pytest.raises(ValueError, match="toy0"):
        PairDataset([seq], frame_stride=1)


def test_augmentation_keeps_targets_and_is_deterministic():
    seq = _sequence()
    plain = PairDataset([seq], frame_stride=4, input_size=(32, 32))
    jittered = PairDataset([seq], frame_stride=4, input_size=(32, 32), jitter=ColorJitter(), seed=5)
    a, b = plain[3], jittered[3]
    torch.testing.assert_close(a["target"], b["target"], rtol=0, atol=0)
    assert not torch.equal(a["prev"], b["prev"])
    torch.testing.assert_close(jittered[3]["prev"], b["prev"], rtol=0, atol=0)
    jittered.set_epoch(1)
    assert not torch.equal(jittered[3]["prev"], b["prev"])
    # one draw for both frames: the same factors move both frames alike
    diff_prev = (b["prev"] - a["prev"]).mean()
    diff_cur = (b["cur"] - a["cur"]).mean()
    assert torch.sign(diff_prev) == torch.sign(diff_cur)


def test_jitter_identity_and_brightness():
    rng = np.random.default_rng(0)
    image = rng.uniform(0.2, 0.8, (8, 8, 3)).astype(np.float32)
    identity = JitterParams(1.0, 1.0, 1.0, 0.0)
    np.testing.assert_allclose(apply_jitter(image, identity), image, atol=1e-6)
    brighter = apply_jitter(image, JitterParams(1.1, 1.0, 1.0, 0.0))
    np.testing.assert_allclose(brighter, np.clip(image * 1.1, 0, 1), atol=1e-6)
    hue = apply_jitter(image, JitterParams(1.0, 1.0, 1.0, 0.1))
    gray = np.array([0.299, 0.587, 0.114], dtype=np.float32)
    np.testing.assert_allclose(hue @ gray, image @ gray, atol=1e-3)  # hue keeps luma
    assert np.abs(hue - image).max() > 0.01
    with pytest.raises(ValueError, match="brightness"):
        ColorJitter(brightness=1.5)


def test_frames_are_prepared_exactly_as_the_tracker_prepares_them():
    seq = _sequence(size=40)
    data = PairDataset([seq], frame_stride=4, input_size=(10, 12), crop=(4, 2, 30, 36))
    item = data[2]
    expected = prepare_frame(seq.frame(int(item["cur_index"])), (10, 12), (4, 2, 30, 36))
    assert item["cur"].shape == (3, 10, 12)
    np.testing.assert_array_equal(item["cur"].numpy(), expected)


def test_flow_provider_sees_the_unjittered_uint8_frames():
    seq = _sequence()
    seen = []

    def provider(s, prev, cur, prev_rgb, cur_rgb):
        seen.append((s, prev, cur, prev_rgb.copy()))
        return np.full((*prev_rgb.shape[:2], 2), float(cur - prev), dtype=np.float32)

    data = PairDataset(
        [seq], frame_stride=4, input_size=(16, 16), jitter=ColorJitter(), flow_provider=provider
    )
    item = data[1]
    assert item["flow"].shape == (2, 16, 16) and float(item["flow"][0, 0, 0]) == 4.0
    _, prev, _, prev_rgb = seen[0]
    np.testing.assert_array_equal(
        prev_rgb,
        (prepare_frame(seq.frame(prev), (16, 16)) * 255)
        .round()
        .astype(np.uint8)
        .transpose(1, 2, 0),
    )


def test_cached_frames_equal_decoded_frames():
    seq = _sequence()
    cached = PairDataset([seq], frame_stride=2, input_size=(16, 16), cache_frames=True)
    fresh = PairDataset([seq], frame_stride=2, input_size=(16, 16))
    for index in (0, 1, 0):
        torch.testing.assert_close(cached[index]["cur"], fresh[index]["cur"], rtol=0, atol=0)


def test_parse_sim_spec():
    assert parse_sim_spec("sim:3:400") == {"seed": 3, "frames": 400}
    assert parse_sim_spec("sim:7:50:nasal:128x96") == {
        "seed": 7,
        "frames": 50,
        "scene": "nasal",
        "size": (128, 96),
    }
    for bad in ("sim:3", "sim:a:4", "sim:1:2:colon:12", "nosim:1:2"):
        with pytest.raises(ValueError, match="sim"):
            parse_sim_spec(bad)


def test_mirrored_pairs_carry_the_mirrored_motion():
    from remote_core.geometry import relative_pose, vec_to_pose
    from remote_core.sim import exact_flow
    from remote_core.train.augment import mirror_pose
    from remote_core.train.sources import simulate_sequence

    seq = simulate_sequence("sim:21:13:colon:64x64")
    plain = PairDataset([seq], frame_stride=4, input_size=(64, 64))
    mirrored = PairDataset([seq], frame_stride=4, input_size=(64, 64), mirror=True, seed=1)
    seen = set()
    for index in range(len(plain)):
        a, b = plain[index], mirrored[index]
        truth = relative_pose(seq.poses[int(a["prev_index"])], seq.poses[int(a["cur_index"])])
        for axes in ("", "x", "y", "xy"):
            if np.array_equal(_mirror(a["prev"].numpy(), axes), b["prev"].numpy()):
                assert np.array_equal(_mirror(a["cur"].numpy(), axes), b["cur"].numpy())
                seen.add(axes)
                np.testing.assert_allclose(
                    vec_to_pose(b["target"].double().numpy()), mirror_pose(truth, axes), atol=1e-6
                )
                break
        else:
            raise AssertionError(f"pair {index}: frame is not a mirror of the original")
    assert len(seen) >= 3

    # Geometry: the mirrored scene (depth flipped) moving by S T S gives exactly the flipped
    # flow of the original (camera centred on the pixel grid, so flipping is a mirror).
    depth = seq.depth(0)
    K = np.array([[50.0, 0.0, 31.5], [0.0, 50.0, 31.5], [0.0, 0.0, 1.0]])
    motion = relative_pose(seq.poses[0], seq.poses[8])
    flow, valid = exact_flow(depth, np.eye(4), motion, K)
    for axes in ("x", "y", "xy"):
        flow_m, valid_m = exact_flow(
            _mirror(depth[None], axes)[0], np.eye(4), mirror_pose(motion, axes), K
        )
        expected = _mirror(flow.transpose(2, 0, 1), axes).copy()
        for axis, channel in (("x", 0), ("y", 1)):
            if axis in axes:
                expected[channel] *= -1
        np.testing.assert_allclose(flow_m.transpose(2, 0, 1), expected, atol=1e-4)
        np.testing.assert_array_equal(valid_m, _mirror(valid[None], axes)[0])


def _mirror(image: np.ndarray, axes: str) -> np.ndarray:
    """[C, H, W] flipped left-right ("x") and/or up-down ("y")."""
    if "x" in axes:
        image = image[:, :, ::-1]
    if "y" in axes:
        image = image[:, ::-1, :]
    return image
