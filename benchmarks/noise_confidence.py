"""How much the synthetic detector confidence says about the 2D error (Pearson correlations).

Training samples (4 views, noise level 1, the default cameras) from synthetic clips or mocap
folders; the error of a detected joint is its distance to the exact projection, as a fraction
of the view's body size.  Printed: the correlation of confidence and error over all detected
joints (per joint), and of a view's mean confidence and mean error (per view and window).

    python benchmarks/noise_confidence.py
    python benchmarks/noise_confidence.py --data ../shared/data/mocap/bandai --samples 400
"""

from __future__ import annotations

import argparse

import numpy as np

from flex2anim.data.clips import synthetic_clip
from flex2anim.data.dataset import FlexDataset, build_clip_cache
from flex2anim.data.noise import body_size
from flex2anim.data.projection import camera_to_pixels
from flex2anim.skeleton import INPUT_INDICES


def sample_errors(dataset: FlexDataset, count: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per sample: ``(K, T, N)`` confidences and relative errors (NaN where not detected)."""
    confidences, errors = [], []
    for index in range(count):
        sample = dataset[index]
        points = sample["points_camera"][:, :, list(INPUT_INDICES)] + sample["root_camera"][:, :, None]
        exact = camera_to_pixels(points.astype(np.float64), sample["focal_px"], sample["principal_px"])
        keypoints = sample["keypoints_px"]
        present = keypoints[..., 2] > 0
        size = body_size(exact, np.ones(present.shape, dtype=bool))
        error = np.linalg.norm(keypoints[..., :2] - exact, axis=-1) / size[..., None]
        confidences.append(np.where(present, keypoints[..., 2], np.nan))
        errors.append(np.where(present, error, np.nan))
    return confidences, errors


def correlations(confidences: list[np.ndarray], errors: list[np.ndarray]) -> tuple[float, float]:
    """``(per joint, per view)`` Pearson correlation of confidence and error."""
    conf = np.concatenate([c.ravel() for c in confidences])
    err = np.concatenate([e.ravel() for e in errors])
    keep = np.isfinite(conf)
    per_joint = float(np.corrcoef(conf[keep], err[keep])[0, 1])
    view_conf = np.concatenate([np.nanmean(c, axis=(1, 2)) for c in confidences])
    view_err = np.concatenate([np.nanmean(e, axis=(1, 2)) for e in errors])
    keep = np.isfinite(view_conf)
    return per_joint, float(np.corrcoef(view_conf[keep], view_err[keep])[0, 1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", action="append", default=[], help="mocap folder (repeatable); synthetic clips when absent")
    parser.add_argument("--samples", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if args.data:
        clips = build_clip_cache(args.data)
    else:
        clips = [synthetic_clip(np.random.default_rng(i), frames=200, name=f"synthetic_{i}.bvh") for i in range(32)]
    dataset = FlexDataset(clips, split="all", views=4, noise=1.0, seed=args.seed, epoch_length=args.samples)
    per_joint, per_view = correlations(*sample_errors(dataset, args.samples))
    print(f"{args.samples} samples x 4 views, noise 1: correlation(confidence, error) "
          f"per joint {per_joint:+.3f}, per view {per_view:+.3f}")


if __name__ == "__main__":
    main()
