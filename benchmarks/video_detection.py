"""Videos in (issue 13) on the Pose2Sim demo's four real videos (a benchmark, not a test; prints
its figures).

1. Frame geometry: cam01/cam02 are 1080 px wide, cam03/cam04 and the OpenPose detections 1088 px.
   The black rows at the top and bottom of each frame are counted to tell how the narrower videos
   were made from the 1088 px ones (scaled by width ratio and letterboxed); detections are mapped
   back to the 1088 px pixels with that, before any comparison.
2. Detection speed: decoding + MediaPipe Pose per video (frames/s, wall and CPU).
3. Agreement with the demo's OpenPose detections (``pose-associated/``, BODY_25B) on the joints
   both have: median and 90th percentile pixel distance per joint and per camera; and the frames
   where the two disagree on left/right (the distance shrinks with one side's labels swapped).
4. Synchronisation: the demo's keypoints (OpenPose, and these detections) cut at 0/7/13/22
   frames, cam03 also resampled 60 -> 30 fps; the error of every recovered offset, in frames.
5. Whole process: ``flex2anim run cam01..04.mp4 -o clip.bvh`` timed (start-up, decoding,
   detection, reconstruction, BVH), with the default refinement and with ``--no-refine``.
6. Accuracy against Pose2Sim's triangulation (PA-MPJPE on the 12 limb joints, as
   ``flex2anim eval --pose2sim`` does), the shipped model on these detections beside the same
   model on the OpenPose detections.

Usage::

    python benchmarks/video_detection.py [--skip-run]
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from flex2anim.evaluation import metrics  # noqa: E402
from flex2anim.evaluation.pose2sim import (  # noqa: E402
    CALIBRATION_FROM_TRC, LIMB_JOINTS, demo_folder, flex_limb_points, read_calibration, read_trc,
)
from flex2anim.keypoints import load_keypoints  # noqa: E402
from flex2anim.keypoints.layouts import LAYOUTS  # noqa: E402
from flex2anim.keypoints.mapping import keypoints_to_input_joints  # noqa: E402
from flex2anim.sync import Track, estimate_offsets  # noqa: E402
from flex2anim.video.decode import probe_video, read_frame_at, read_frames  # noqa: E402
from flex2anim.video.detect import MediaPipePose  # noqa: E402

TRIAL = demo_folder() / "S00_P00_SingleParticipant" / "S00_P00_T01_BalancingTrial"
CAMERAS = ("cam01", "cam02", "cam03", "cam04")
#: A row whose brightest pixel is below this is a black bar.
BAR_LEVEL = 40
CUTS = (0, 7, 13, 22)


def black_rows(frame: np.ndarray) -> tuple[int, int]:
    """Black rows at the top and at the bottom of an RGB frame."""
    dark = frame.max(axis=(1, 2)) < BAR_LEVEL
    top = int(np.argmin(dark)) if not dark.all() else len(dark)
    bottom = int(np.argmin(dark[::-1])) if not dark.all() else len(dark)
    return top, bottom


def to_openpose_pixels(keypoints: np.ndarray, scale: float, top: float) -> np.ndarray:
    """Video pixels -> the 1088 px frames' pixels: ``x * s``, ``(y - top) * s``."""
    out = keypoints.copy()
    out[..., 0] *= scale
    out[..., 1] = (out[..., 1] - top) * scale
    return out


def spread(values: np.ndarray) -> tuple[float, float]:
    """Median and 90th percentile (NaN for no values)."""
    return (float(np.median(values)), float(np.percentile(values, 90))) if len(values) else (np.nan, np.nan)


def cut_tracks(views: list[tuple[str, np.ndarray, int, int]]) -> list[Track]:
    length = 100 - max(CUTS)
    tracks = []
    for k, (name, kp, w, h) in enumerate(views):
        if k == 2:
            tracks.append(Track(name, kp[CUTS[k]::2][: length // 2], 30.0, w, h))
        else:
            tracks.append(Track(name, kp[CUTS[k]:CUTS[k] + length], 60.0, w, h))
    return tracks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip-run", action="store_true", help="Skip the whole-process timing (5).")
    args = parser.parse_args()
    videos = [TRIAL / "videos" / f"{c}.mp4" for c in CAMERAS]
    openpose = load_keypoints([TRIAL / "pose-associated"])
    print(f"load average: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs (wall times include waiting for a busy CPU)")

    print("\n1. frame geometry (frame 0; OpenPose/calibration frames are "
          f"{openpose.views[0].width}x{openpose.views[0].height})")
    mapping = {}
    for name, path, view in zip(CAMERAS, videos, openpose.views):
        info = probe_video(path)
        top, bottom = black_rows(read_frame_at(info, 0))
        scale = view.width / info.width
        content = info.height - top - bottom
        mapping[name] = (scale, float(top))
        print(f"  {name}: {info.width}x{info.height}, {info.fps:g} fps, {info.frame_count} frames, rotation {info.rotation}; "
              f"black rows top {top}, bottom {bottom}; picture {info.width}x{content} "
              f"= {view.width}x{view.height} scaled by {1 / scale:.4f} -> {view.height / scale:.1f} rows")

    print("\n2. detection speed (decode + MediaPipe Pose, model complexity 1)")
    detector = MediaPipePose()
    detections = {}
    for name, path in zip(CAMERAS, videos):
        info = probe_video(path)
        wall, cpu = time.perf_counter(), time.process_time()
        detections[name] = detector.detect(read_frames(info), info.width, info.height)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        print(f"  {name} {info.width}x{info.height}: {info.frame_count / wall:.1f} frames/s wall, "
              f"{info.frame_count / cpu:.1f} frames/s per CPU second (target >= 20)")

    print("\n3. distance to OpenPose pose-associated, pixels of the 1088x1920 frames: median / 90th percentile")
    common = [n for n in LAYOUTS["body25b"] if n in LAYOUTS["mediapipe33"]]
    op_index = [LAYOUTS["body25b"].index(n) for n in common]
    mp_index = [LAYOUTS["mediapipe33"].index(n) for n in common]
    swapped = [LAYOUTS["mediapipe33"].index(n.replace("left_", "#").replace("right_", "left_").replace("#", "right_"))
               for n in common]
    table = {}
    for name, view in zip(CAMERAS, openpose.views):
        ours = to_openpose_pixels(detections[name], *mapping[name])
        theirs = view.keypoints[:, op_index]
        both = (ours[:, mp_index, 2] > 0) & (theirs[..., 2] > 0)
        gaps = np.linalg.norm(ours[:, mp_index, :2] - theirs[..., :2], axis=-1)
        gaps_swapped = np.linalg.norm(ours[:, swapped, :2] - theirs[..., :2], axis=-1)
        table[name] = [spread(gaps[both[:, j], j]) for j in range(len(common))]
        frame_gap = np.array([np.median(g[b]) if b.any() else np.nan for g, b in zip(gaps, both)])
        frame_swapped = np.array([np.median(g[b]) if b.any() else np.nan for g, b in zip(gaps_swapped, both)])
        flips = np.nonzero(frame_swapped < 0.5 * frame_gap)[0]
        table[name].append(spread(gaps[both]))
        print(f"  {name}: all joints {table[name][-1][0]:.1f} / {table[name][-1][1]:.1f} px; frames with left/right "
              f"swapped between the detectors: {len(flips)}" + (f" ({flips.min()}-{flips.max()})" if len(flips) else ""))
    print("\n| joint | " + " | ".join(CAMERAS) + " |")
    print("|---|" + "---|" * len(CAMERAS))
    for j, joint in enumerate(common + ["all"]):
        print(f"| {joint} | " + " | ".join(f"{table[c][j][0]:.1f} / {table[c][j][1]:.1f}" for c in CAMERAS) + " |")

    print(f"\n4. synchronisation: views cut at {CUTS} frames, cam03 resampled 60 -> 30 fps; error of the offsets (frames)")
    for label, views, layout in (
        ("OpenPose", [(v.name, v.keypoints, v.width, v.height) for v in openpose.views], "body25b"),
        ("MediaPipe", [(c, detections[c], 1088, 1920) for c in CAMERAS], "mediapipe33"),
    ):
        offsets, confidence, fps = estimate_offsets(cut_tracks(views), layout)
        errors = offsets * fps - np.array(CUTS)
        print(f"  {label}: found {', '.join(f'{o * fps:+.1f}' for o in offsets)}; errors "
              f"{', '.join(f'{e:+.1f}' for e in errors)}; confidence {', '.join(f'{c:.2f}' for c in confidence)}; "
              f"{'all within 1 frame' if np.all(np.abs(errors) <= 1) else 'NOT all within 1 frame'}")

    if not args.skip_run:
        print("\n5. whole process: flex2anim run cam01.mp4 cam02.mp4 cam03.mp4 cam04.mp4 -o clip.bvh [--no-refine]")
        for extra in ([], ["--no-refine"]):
            with tempfile.TemporaryDirectory() as scratch:
                before = resource.getrusage(resource.RUSAGE_CHILDREN)
                wall = time.perf_counter()
                subprocess.run([sys.executable, "-m", "flex2anim", "run", *map(str, videos), "-o", str(Path(scratch) / "clip.bvh"),
                                *extra], check=True, capture_output=True)
                wall = time.perf_counter() - wall
                after = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
            print(f"  4 x 100 frames -> BVH{' ' + extra[0] if extra else ''}: wall {wall:.1f} s, CPU {cpu:.1f} s (target <= 40 s)")

    print("\n6. PA-MPJPE (mm) against Pose2Sim's triangulation, 12 limb joints, shipped model, 4 views")
    import torch

    from flex2anim.model.checkpoint import load_flex_model

    model = load_flex_model(None, torch.device("cpu"))
    calibration = read_calibration(next((demo_folder() / "S00_Calibration").glob("*.toml")))
    trc = read_trc(next(p for p in sorted((TRIAL / "pose-3d").glob("*.trc")) if "filt" not in p.name))
    reference = trc.positions[:, [trc.names.index(m) for m, _ in LIMB_JOINTS]] @ CALIBRATION_FROM_TRC.T
    for label, joints, sizes in (
        ("OpenPose pose-associated", np.stack([keypoints_to_input_joints(v.keypoints, "body25b") for v in openpose.views]),
         [(v.width, v.height) for v in openpose.views]),
        ("MediaPipe on the videos", np.stack([keypoints_to_input_joints(detections[c], "mediapipe33") for c in CAMERAS]),
         [probe_video(p).width for p in videos]),
    ):
        if label.startswith("MediaPipe"):
            sizes = [(w, 1920) for w in sizes]
        frames = min(joints.shape[1], len(reference))
        widths = np.array([s[0] for s in sizes], dtype=float)
        heights = np.array([s[1] for s in sizes], dtype=float)
        pred = flex_limb_points(model, joints[:, :frames], widths, heights)
        ref_cam = calibration.to_camera(reference[:frames])[: len(joints)]
        print(f"  {label}: {metrics.pa_mpjpe(pred, ref_cam):.1f} mm ({frames} frames)")


if __name__ == "__main__":
    main()
