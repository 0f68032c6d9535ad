"""A clip at another frame rate than the model's: fed as it is vs resampled to the model's rate.

Synthetic samples of held-out mocap clips (validation split by name hash) at ``--fps``
(default 60), moving cameras, detector-like noisy 2D; the model runs on the whole window either
at the clip's rate or through ``flex2anim.resample`` (to its training rate and back).  Printed:
MPJPE (mm, root-relative camera-frame joints, protocol #1) per view count, both ways.

    python benchmarks/frame_rate.py --data ../shared/data/mocap/bandai
    python benchmarks/frame_rate.py --data ../shared/data/mocap/bandai --no-roll   # cameras without the wide roll
    python benchmarks/frame_rate.py --data ../shared/data/mocap/bandai --model RUN/model_best.pt
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np
import torch

from flex2anim.data.dataset import FlexDataset, build_clip_cache
from flex2anim.data.sample import SampleConfig
from flex2anim.inference import predict
from flex2anim.model import load_model, rotations_to_points
from flex2anim.normalize import model_inputs
from flex2anim.resample import resample_outputs, to_model_rate


def sample_mpjpe(model: torch.nn.Module, sample: dict[str, np.ndarray], fps: float, resample: bool) -> float:
    """MPJPE in mm of one sample's prediction over its views, frames and 26 points."""
    keypoints = sample["keypoints_px"].astype(np.float64)
    widths, heights = sample["image_size"][:, 0], sample["image_size"][:, 1]
    net, back = to_model_rate(keypoints, fps, model.fps) if resample else (keypoints, None)
    inputs = model_inputs(net, widths, heights)
    raw = predict(model, inputs, np.ones(len(keypoints), dtype=bool))
    if back is not None:
        raw = replace(raw, **resample_outputs(raw, back))
    points = rotations_to_points(
        torch.as_tensor(raw.local_rotations[None]), torch.as_tensor(raw.root_rotations[None]),
        torch.as_tensor(raw.bone_lengths[None]),
    )[0].numpy()
    return float(np.linalg.norm(points - sample["points_camera"], axis=-1).mean() * 1000.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", action="append", required=True, help="mocap folder (repeatable)")
    parser.add_argument("--model", help="model file (default: the shipped model)")
    parser.add_argument("--fps", type=float, default=60.0, help="frame rate of the synthetic clips")
    parser.add_argument("--frames", type=int, default=128, help="frames per sample at --fps")
    parser.add_argument("--samples", type=int, default=48, help="samples per view count")
    parser.add_argument("--views", type=int, nargs="+", default=[1, 4])
    parser.add_argument("--no-roll", action="store_true", help="no in-plane roll of the views (cameras' own small roll only)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    model = load_model(args.model)
    clips = build_clip_cache(args.data, progress=False)
    roll = "no wide roll" if args.no_roll else "wide roll"
    print(f"model fps {model.fps:g}, clips at {args.fps:g} fps, {args.frames} frames, {args.samples} samples, "
          f"noisy 2D, moving cameras, {roll}")
    for views in args.views:
        dataset = FlexDataset(clips, split="val", window=args.frames, views=views, noise=1.0, seed=7,
                              epoch_length=args.samples, fps=args.fps, moving=1.0, mirror_prob=0.0, cycle_clips=True,
                              config=SampleConfig(roll=not args.no_roll))
        samples = [dataset[i] for i in range(args.samples)]
        as_is = np.mean([sample_mpjpe(model, s, args.fps, False) for s in samples])
        resampled = np.mean([sample_mpjpe(model, s, args.fps, True) for s in samples])
        print(f"{views} view(s): as it is {as_is:.1f} mm, resampled to {model.fps:g} fps {resampled:.1f} mm")


if __name__ == "__main__":
    main()
