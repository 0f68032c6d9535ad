"""Foot skate and floor penetration before and after clean-up (a benchmark; prints its figures).

Synthetic clips with known contacts: real mocap (walks, turns, runs of the Bandai set, or a
synthetic motion without the data) seen by 4 static virtual cameras with detector noise
(:func:`flex2anim.data.sample.make_sample`).  The "prediction" comes from

* ``--source model``: the network (``--model`` or the shipped one) on the sample's keypoints;
* ``--source simulated`` (default when no model exists): the ground truth corrupted like a network
  output: smooth joint-rotation noise (~3 degrees), root depth drift and jitter, contact
  probabilities blurred with flickers.  It measures the clean-up alone.

Each is reconstructed twice, with every clean-up step off (``--no-contact-smoothing --no-foot-lock
--no-floor``) and with the defaults.  Figures (means over clips):

* foot skate: mean horizontal speed of the toe-base joints during ground-truth contact, cm/s;
* floor penetration: mean depth of the lowest foot point below ``y = 0``, over all frames, cm;
* MPJPE: root-relative (after one rotation of the whole clip onto the ground truth), mm; and
  global (all points, after one rigid alignment of the whole clip to the ground truth), mm.

Usage::

    python benchmarks/cleanup_figures.py [--data DIR] [--clips 8] [--frames 240] [--source model|simulated]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation

from flex2anim.cleanup import CleanupOptions
from flex2anim.data.clips import Clip, load_clip, synthetic_clip
from flex2anim.data.sample import SampleConfig, make_sample
from flex2anim.inference import (
    RawPrediction,
    RunOptions,
    answer_to_motion,
    camera_root_positions,
    pelvis_image_units,
    reconstruct_joints,
    reliable_frames,
)
from flex2anim.kinematics import skeleton_points
from flex2anim.normalize import model_inputs
from flex2anim.refine import NetworkAnswer
from flex2anim.skeleton import FOOT_JOINTS, NUM_JOINTS, Skeleton

OFF = CleanupOptions(contact_smoothing=False, foot_lock=False, floor=False)
ON = CleanupOptions()
_TOE_ENDS = (NUM_JOINTS, NUM_JOINTS + 1)


def _default_data() -> Path:
    shared = Path(os.environ.get("FLEX2ANIM_SHARED", Path(__file__).resolve().parents[1].parent / "shared"))
    return shared / "data" / "mocap" / "bandai"


def _clips(data: Path, count: int, rng: np.random.Generator) -> list[Clip]:
    kinds = ("_walk_", "_walk-turn-left_", "_walk-turn-right_", "_run_")
    files = sorted(p for p in data.glob("*.bvh*") if any(k in p.name for k in kinds)) if data.is_dir() else []
    if not files:
        print(f"no mocap walks under {data}; using synthetic motions")
        return [synthetic_clip(rng, frames=400, name=f"synthetic{i}") for i in range(count)]
    chosen = [files[i] for i in rng.choice(len(files), size=min(count, len(files)), replace=False)]
    return [load_clip(path) for path in chosen]


def _simulated_prediction(sample: dict[str, np.ndarray], rng: np.random.Generator) -> RawPrediction:
    """The sample's ground truth corrupted like a network output."""
    frames = sample["local_rotations"].shape[0]
    noise = gaussian_filter1d(rng.normal(0.0, 0.05 * np.sqrt(8.0), (frames, NUM_JOINTS, 3)), 4.0, axis=0)
    noise[:, 0] = 0.0
    local = (Rotation.from_rotvec(noise.reshape(-1, 3)) * Rotation.from_matrix(
        sample["local_rotations"].reshape(-1, 3, 3).astype(np.float64))).as_matrix().reshape(frames, NUM_JOINTS, 3, 3)
    local[:, 0] = np.eye(3)
    views = sample["root_depth"].shape[0]
    drift = np.cumsum(rng.normal(0.0, 0.002, (views, frames)), axis=1)
    depth = sample["root_depth"] * (1.0 + drift + rng.normal(0.0, 0.01, (views, frames)))
    truth = sample["contacts"].astype(np.float64)
    probabilities = np.clip(gaussian_filter1d(truth, 1.5, axis=0) + rng.normal(0.0, 0.15, truth.shape), 0.0, 1.0)
    flicker = rng.random(truth.shape) < 0.03
    probabilities[flicker] = 1.0 - probabilities[flicker]
    return RawPrediction(local.astype(np.float32), sample["root_rotations"], depth.astype(np.float32),
                         sample["bone_lengths"], probabilities.astype(np.float32))


def _rigid_fit(source: np.ndarray, target: np.ndarray, translate: bool = True) -> np.ndarray:
    """``source`` points ``(N, 3)`` moved by the best rotation (+ translation) onto ``target``."""
    mu_s, mu_t = (source.mean(0), target.mean(0)) if translate else (np.zeros(3), np.zeros(3))
    u, _, vt = np.linalg.svd((source - mu_s).T @ (target - mu_t))
    d = np.sign(np.linalg.det(u @ vt))
    rotation = (u @ np.diag([1.0, 1.0, d]) @ vt).T
    return (source - mu_s) @ rotation.T + mu_t


def _figures(motion, truth_points: np.ndarray, contacts: np.ndarray) -> dict[str, float]:
    points = motion.world_points()
    toes = points[:, list(FOOT_JOINTS)]
    speed = np.linalg.norm(np.diff(toes[..., [0, 2]], axis=0), axis=-1) * motion.fps
    planted = contacts[1:].astype(bool) & contacts[:-1].astype(bool)
    lowest = points[:, list(FOOT_JOINTS) + list(_TOE_ENDS), 1].min(axis=1)
    body, truth_body = points - points[:, :1], truth_points - truth_points[:, :1]
    body = _rigid_fit(body.reshape(-1, 3), truth_body.reshape(-1, 3), translate=False).reshape(points.shape)
    relative = np.linalg.norm(body - truth_body, axis=-1)
    aligned = _rigid_fit(points.reshape(-1, 3), truth_points.reshape(-1, 3)).reshape(points.shape)
    return {
        "skate_cm_s": 100.0 * float(speed[planted].mean()) if planted.any() else float("nan"),
        "penetration_cm": 100.0 * float(np.maximum(-lowest, 0.0).mean()),
        "mpjpe_mm": 1000.0 * float(relative.mean()),
        "global_mm": 1000.0 * float(np.linalg.norm(aligned - truth_points, axis=-1).mean()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=_default_data(), help="mocap folder (default: shared Bandai)")
    parser.add_argument("--clips", type=int, default=8)
    parser.add_argument("--frames", type=int, default=240)
    parser.add_argument("--source", choices=("model", "simulated"), help="default: model if one exists")
    parser.add_argument("--model", help="model file (default: the shipped model)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    from flex2anim.model import default_model_path

    source = args.source or ("model" if args.model or default_model_path().is_file() else "simulated")
    model = None
    if source == "model":
        import torch

        from flex2anim.model.checkpoint import load_flex_model

        model = load_flex_model(args.model, torch.device("cpu"))
    rng = np.random.default_rng(args.seed)
    config = SampleConfig(window=args.frames, fps=30.0, views=4, moving=0.0, mirror_prob=0.0)
    rows: dict[str, list[dict[str, float]]] = {"off": [], "on": []}
    clips = _clips(args.data, args.clips, rng)
    for clip in clips:
        sample = make_sample(clip, rng, config)
        truth_skeleton = Skeleton.from_bone_lengths(sample["bone_lengths"].astype(np.float64))
        truth_rot = sample["local_rotations"].astype(np.float64)
        truth = skeleton_points(truth_skeleton, truth_rot, sample["root_world"].astype(np.float64))
        joints = sample["keypoints_px"].astype(np.float64)
        sizes = sample["image_size"].astype(np.float64)
        names = tuple(f"cam{k}" for k in range(len(sizes)))
        focal = tuple(np.median(sample["focal_px"], axis=1) / sizes.max(axis=1))
        prediction = None if model is not None else _simulated_prediction(sample, rng)
        for label, cleanup in (("off", OFF), ("on", ON)):
            options = RunOptions(focal=focal, reference_view=0, cleanup=cleanup, refine=None)
            if model is not None:
                result = reconstruct_joints(model, joints, sizes[:, 0], sizes[:, 1], names, float(sample["fps"]), options)
            else:
                inputs = np.stack([model_inputs(joints[k], *sizes[k]) for k in range(len(sizes))])
                reliable = reliable_frames(joints[..., 2])
                positions = camera_root_positions(pelvis_image_units(inputs, reliable), prediction.root_depth, focal)
                answer = NetworkAnswer(prediction.local_rotations, prediction.bone_lengths, prediction.root_rotations,
                                       positions, prediction.contacts, reliable)
                result = answer_to_motion(answer, names, float(sample["fps"]), 0, options)
            rows[label].append(_figures(result.motion, truth, sample["contacts"]))
    print(f"source: {source}; {len(clips)} clips x {args.frames} frames, 4 static cameras, detector noise; seed {args.seed}")
    print(f"{'clean-up':<10}{'skate cm/s':>12}{'floor pen. cm':>15}{'MPJPE mm':>10}{'global mm':>11}")
    for label in ("off", "on"):
        mean = {key: np.nanmean([row[key] for row in rows[label]]) for key in rows[label][0]}
        print(f"{label:<10}{mean['skate_cm_s']:>12.1f}{mean['penetration_cm']:>15.2f}{mean['mpjpe_mm']:>10.1f}{mean['global_mm']:>11.1f}")


if __name__ == "__main__":
    main()
