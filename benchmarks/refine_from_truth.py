"""Where the refinement's own optimum lies: the refinement of `flex2anim eval` (4 static views,
held-out mocap clips, the benchmark's seeded samples) started as usual, then given the true
cameras as one more start (:func:`flex2anim.refine.refine`'s ``cameras``), then with the true
focal lengths held fixed as well; and, started as usual, on the same samples with every
camera's principal point moved to the image centre (the refinement assumes it there; the virtual
cameras have it off by about 1 % of the long side, as real ones do): what that assumption costs.

If a row started at the truth ends as far from it as the usual start, the error comes from the
objective (the 2D noise, the priors), not from the initialisation: what is left for better starts
is the gap between the rows.  Printed per setting (exact and noisy 2D): MPJPE, PA-MPJPE,
relative camera rotation error and focal error, as `flex2anim eval` measures them, and how many
samples kept the start from the truth.

    python benchmarks/refine_from_truth.py --data ../shared/data/mocap/bandai --data ../shared/data/mocap/reactidle --clips 4
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np
import torch

from flex2anim.evaluation import metrics, suite
from flex2anim.evaluation.mocap_eval import (
    EvalConfig, load_clips, select_clip_files, setting_samples, with_centred_principal_points,
)
from flex2anim.inference import image_unit_keypoints, network_answer
from flex2anim.model import load_model
from flex2anim.normalize import DEFAULT_FOCAL
from flex2anim.refine import RefineOptions, refine

STARTS = ("usual starts", "+ the true cameras", "+ the true cameras and focal lengths, fixed",
          "usual starts, principal points at the image centre")


def true_cameras(sample: suite.Sample, reference: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The sample's frame-0 cameras in the reference camera's frame: ``((K, 3, 3) world-from-camera, (K, 3) centres)``."""
    rotations = np.asarray(sample["camera_rotations"], dtype=np.float64)[:, 0]
    centres = np.asarray(sample["camera_centres"], dtype=np.float64)[:, 0]
    to_reference = rotations[reference].T
    return to_reference @ rotations, (centres - centres[reference]) @ to_reference.T


def run(model: torch.nn.Module, sample: suite.Sample, start: str) -> tuple[suite.MethodOutput, bool]:
    """The refinement of one sample from ``start`` (one of :data:`STARTS`), and whether the truth's start won."""
    joints = np.asarray(sample["keypoints_px"], dtype=np.float64)
    size = np.asarray(sample["image_size"], dtype=np.float64)
    views = len(joints)
    fps = float(sample.get("fps", 30.0))
    focal, options = np.full(views, DEFAULT_FOCAL), RefineOptions()
    if start == STARTS[2]:
        focal = np.asarray(sample["focal_px"], dtype=np.float64)[:, 0] / size.max(-1)
        options = replace(options, focal_fixed=True)
    answer = network_answer(model, joints, size[:, 0], size[:, 1], DEFAULT_FOCAL, fps=fps)
    result = refine(answer, image_unit_keypoints(joints, size[:, 0], size[:, 1]), size.max(-1), fps, focal, 0, options,
                    cameras=None if start == STARTS[0] else true_cameras(sample))
    won = any(note.startswith("cameras: the start from the cameras given") for note in result.notes)
    points = result.camera_points()[:, :, list(metrics.EVAL_POINTS)]
    return suite.MethodOutput(points, answer.contacts.astype(np.float64), result.root_rotations, result.seconds, result.focal), won


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", action="append", required=True, help="mocap folder (repeatable)")
    parser.add_argument("--clips", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--views", type=int, default=4)
    args = parser.parse_args()
    torch.manual_seed(args.seed)
    model = load_model()
    clips = load_clips(select_clip_files(args.data, args.clips, args.seed))
    config = EvalConfig(views=(args.views,), seed=args.seed)
    print(f"{len(clips)} held-out clips, {args.views} static views, seed {args.seed}")
    print("| 2D | start | MPJPE (mm) | PA-MPJPE (mm) | cam rot err (deg) | focal err (%) | truth's start kept |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for noise in (False, True):
        samples = setting_samples(clips, args.views, noise, False, config)
        for start in STARTS:
            seen = [with_centred_principal_points(s) for s in samples] if start == STARTS[3] else samples
            runs = [run(model, s, start) for s in seen]
            values = suite.score([r[0] for r in runs], seen)
            kept = "–" if start in (STARTS[0], STARTS[3]) else f"{sum(r[1] for r in runs)} / {len(runs)}"
            print(f"| {'noisy' if noise else 'exact'} | {start} | {values['mpjpe']:.1f} | {values['pa_mpjpe']:.1f} | "
                  f"{values['cam_rot']:.2f} | {values['focal']:.1f} | {kept} |")


if __name__ == "__main__":
    main()
