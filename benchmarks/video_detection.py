"""Videos in (issue 13) on the Pose2Sim demo's four real videos (a benchmark, not a test; prints
its figures).

1. Frame geometry: cam01/cam02 are 1080 px wide, cam03/cam04 and the OpenPose detections 1088 px.
   The black rows at the top and bottom of each frame are counted to tell how the narrower videos
   were made from the 1088 px ones (scaled by width ratio and letterboxed); detections are mapped
   back to the 1088 px pixels with that, before any comparison.
2. Detection speed: decoding (ahead, in a thread) + MediaPipe Pose per video (frames/s, wall and
   CPU); and the four videos through ``detect_videos`` (two at a time on two cores).
3. Agreement with the demo's OpenPose detections (``pose-associated/``, BODY_25B) on the joints
   both have: median and 90th percentile pixel distance per joint and per camera; and the frames
   where the two disagree on left/right (the distance shrinks with one side's labels swapped);
   for MediaPipe's raw output and after its left/right swaps are undone
   (``flex2anim.keypoints.swaps``, what ``detect`` and ``run`` do by default).
4. Synchronisation: the demo's keypoints (OpenPose, and these detections, raw and with the swaps
   undone) cut at 0/7/13/22 frames, cam03 also resampled 60 -> 30 fps; the error of every
   recovered offset, in frames; the same over more cut sets; and how far MediaPipe's detections
   trail OpenPose's in time in each camera (a per-view detector delay auto sync cannot tell from
   a time offset).
5. Whole process: ``flex2anim run cam01..04.mp4 -o clip.bvh`` timed (start-up, decoding,
   detection, reconstruction, BVH), with the default refinement and with ``--no-refine``.
6. Accuracy against Pose2Sim's triangulation (PA-MPJPE on the 12 limb joints, as
   ``flex2anim eval --pose2sim`` does), the shipped model on these detections beside the same
   model on the OpenPose detections, the network alone and refined; and each detection set
   triangulated with the real calibration (DLT): how close those detections can come with the
   cameras known (the reference is a triangulation of the OpenPose detections, so MediaPipe's own
   placement of the joints counts against it). For MediaPipe also the refined joints scored against
   the reference as many whole frames earlier as its detections trail OpenPose's (section 4): the
   reference is in OpenPose's time base.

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

from flex2anim.evaluation.pose2sim import (  # noqa: E402
    LIMB_INPUT, demo_folder, flex_limb_points, flex_refined_limb_points, limb_reference, limb_scores, read_calibration,
    read_trc, triangulate_calibrated,
)
from flex2anim.evaluation.timing import detector_delay  # noqa: E402
from flex2anim.keypoints import load_keypoints  # noqa: E402
from flex2anim.keypoints.layouts import LAYOUTS, mirror_indices  # noqa: E402
from flex2anim.keypoints.mapping import keypoints_to_input_joints  # noqa: E402
from flex2anim.keypoints.swaps import fix_left_right_swaps  # noqa: E402
from flex2anim.sync import Track, estimate_offsets  # noqa: E402
from flex2anim.video.decode import probe_video, read_ahead, read_frame_at, read_frames  # noqa: E402
from flex2anim.video.detect import MediaPipePose  # noqa: E402
from flex2anim.video.tracks import detect_videos  # noqa: E402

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


def frame_span(mask: np.ndarray) -> str:
    """``"29 (41-73)"``: how many frames a ``(T,)`` mask holds and the first and last."""
    index = np.nonzero(mask)[0]
    return f"{len(index)}" + (f" ({index.min()}-{index.max()})" if len(index) else "")


def cut_tracks(views: list[tuple[str, np.ndarray, int, int]], cuts: tuple[int, ...] = CUTS, halve: bool = True) -> list[Track]:
    """The 60 fps views cut at ``cuts`` frames to one length; with ``halve`` view 2 resampled to 30 fps."""
    length = 100 - max(cuts)
    tracks = []
    for k, (name, kp, w, h) in enumerate(views):
        if k == 2 and halve:
            tracks.append(Track(name, kp[cuts[k]::2][: length // 2], 30.0, w, h))
        else:
            tracks.append(Track(name, kp[cuts[k]:cuts[k] + length], 60.0, w, h))
    return tracks


def cut_sets(count: int, seed: int = 0) -> list[tuple[tuple[int, ...], bool]]:
    """``(cuts, halve)``: the 0/7/13/22 cut with and without the 30 fps view, then ``count`` seeded
    random cuts (0 for view 0, 0-24 frames for the others; the 30 fps view one time in two)."""
    rng = np.random.default_rng(seed)
    random = [((0, *map(int, rng.integers(0, 25, 3))), bool(rng.integers(0, 2))) for _ in range(count)]
    return [(CUTS, True), (CUTS, False), *random]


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

    print("\n2. detection speed (decode + MediaPipe Pose, model complexity 1), one video at a time, "
          "decoded ahead in a thread as `detect` does")
    detector = MediaPipePose(fix_swaps=False)
    raw = {}
    for name, path in zip(CAMERAS, videos):
        info = probe_video(path)
        wall, cpu = time.perf_counter(), time.process_time()
        raw[name] = detector.detect(read_ahead(read_frames(info)), info.width, info.height)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        print(f"  {name} {info.width}x{info.height}: {info.frame_count / wall:.1f} frames/s wall, "
              f"{info.frame_count / cpu:.1f} frames/s per CPU second (target >= 20)")
    wall, cpu = time.perf_counter(), time.process_time()
    together, _ = detect_videos(videos, MediaPipePose(fix_swaps=False), progress=False)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    frames = sum(len(track.keypoints) for track in together)
    same = all(np.array_equal(track.keypoints, raw[name]) for track, name in zip(together, CAMERAS))
    print(f"  all four through detect_videos ({min(len(videos), os.cpu_count() or 1)} at a time): {wall:.1f} s wall, "
          f"{frames / wall:.1f} frames/s in all, {frames / cpu:.1f} per CPU second; keypoints identical to "
          f"one at a time: {same}")

    fixes = {name: fix_left_right_swaps(raw[name], "mediapipe33") for name in CAMERAS}
    detections = {name: fix.keypoints for name, fix in fixes.items()}
    seconds = time.perf_counter()
    for name in CAMERAS:
        fix_left_right_swaps(raw[name], "mediapipe33")
    seconds = time.perf_counter() - seconds
    print(f"  left/right swaps undone in {', '.join(f'{n} {frame_span(fixes[n].swapped)}' for n in CAMERAS)}; "
          f"{1000 * seconds / len(CAMERAS):.1f} ms per 100-frame view")

    print("\n3. distance to OpenPose pose-associated, pixels of the 1088x1920 frames: median / 90th percentile")
    common = [n for n in LAYOUTS["body25b"] if n in LAYOUTS["mediapipe33"]]
    op_index = [LAYOUTS["body25b"].index(n) for n in common]
    mp_index = [LAYOUTS["mediapipe33"].index(n) for n in common]
    swapped = list(mirror_indices("mediapipe33")[mp_index])
    for label, keypoints in (("MediaPipe as it is", raw), ("MediaPipe, left/right swaps undone", detections)):
        print(f"  {label}:")
        table = {}
        for name, view in zip(CAMERAS, openpose.views):
            ours = to_openpose_pixels(keypoints[name], *mapping[name])
            theirs = view.keypoints[:, op_index]
            both = (ours[:, mp_index, 2] > 0) & (theirs[..., 2] > 0)
            gaps = np.linalg.norm(ours[:, mp_index, :2] - theirs[..., :2], axis=-1)
            gaps_swapped = np.linalg.norm(ours[:, swapped, :2] - theirs[..., :2], axis=-1)
            table[name] = [spread(gaps[both[:, j], j]) for j in range(len(common))]
            frame_gap = np.array([np.median(g[b]) if b.any() else np.nan for g, b in zip(gaps, both)])
            frame_swapped = np.array([np.median(g[b]) if b.any() else np.nan for g, b in zip(gaps_swapped, both)])
            flips = frame_swapped < 0.5 * frame_gap
            table[name].append(spread(gaps[both]))
            print(f"    {name}: all joints {table[name][-1][0]:.1f} / {table[name][-1][1]:.1f} px; frames with left/right "
                  f"swapped between the detectors: {frame_span(flips)}")
        print("\n| joint | " + " | ".join(CAMERAS) + " |")
        print("|---|" + "---|" * len(CAMERAS))
        for j, joint in enumerate(common + ["all"]):
            print(f"| {joint} | " + " | ".join(f"{table[c][j][0]:.1f} / {table[c][j][1]:.1f}" for c in CAMERAS) + " |")
        print()

    print(f"\n4. synchronisation: views cut at {CUTS} frames, cam03 resampled 60 -> 30 fps; error of the offsets (frames)")
    sources = (
        ("OpenPose", [(v.name, v.keypoints, v.width, v.height) for v in openpose.views], "body25b"),
        ("MediaPipe as it is", [(c, raw[c], probe_video(p).width, 1920) for c, p in zip(CAMERAS, videos)], "mediapipe33"),
        ("MediaPipe, swaps undone", [(c, detections[c], probe_video(p).width, 1920) for c, p in zip(CAMERAS, videos)],
         "mediapipe33"),
    )
    for label, views, layout in sources:
        offsets, confidence, fps = estimate_offsets(cut_tracks(views), layout)
        errors = offsets * fps - np.array(CUTS)
        print(f"  {label}: found {', '.join(f'{o * fps:+.1f}' for o in offsets)}; errors "
              f"{', '.join(f'{e:+.1f}' for e in errors)}; confidence {', '.join(f'{c:.2f}' for c in confidence)}; "
              f"{'all within 1 frame' if np.all(np.abs(errors) <= 1) else 'NOT all within 1 frame'}")
    delays = [detector_delay(keypoints_to_input_joints(to_openpose_pixels(detections[c], *mapping[c]), "mediapipe33"),
                             keypoints_to_input_joints(v.keypoints, "body25b"), openpose.fps) for c, v in zip(CAMERAS, openpose.views)]
    # MediaPipe's own delay differs between cameras; what the sync should find is the cut less that
    # difference (a view whose detections trail by d frames more looks as if it had started d earlier).
    lag = np.array([d for d, _ in delays]) - delays[0][0]
    sets = cut_sets(10)
    print(f"  {len(sets)} cut sets ({CUTS} with and without the 30 fps view, then 10 seeded random ones, "
          "cuts 0-24 frames, cam03 at 30 fps one time in two): the largest error of each set (frames)")
    for label, views, layout in (*sources, ("MediaPipe, swaps undone, against the cuts less its delays", sources[-1][1],
                                            sources[-1][2])):
        worst = []
        for cuts, halve in sets:
            offsets, _, fps = estimate_offsets(cut_tracks(views, cuts, halve), layout)
            expected = np.array(cuts) - (lag if label.endswith("delays") else 0.0)
            worst.append(float(np.max(np.abs(offsets * fps - expected))))
        print(f"  {label}: {' '.join(f'{w:.1f}' for w in worst)}; {sum(w <= 1 for w in worst)} of {len(sets)} sets "
              f"all within 1 frame, largest error {max(worst):.1f}")
    print("  MediaPipe (swaps undone) trails OpenPose in the same camera by: "
          + ", ".join(f"{c} {d:+.2f} frames ({r:.1f} px left)" for c, (d, r) in zip(CAMERAS, delays)))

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

    print("\n6. PA-MPJPE (mm) against Pose2Sim's triangulation, 12 limb joints, shipped model, 4 views: "
          "the network alone (--no-refine) and refined (what run does by default); the same detections "
          "triangulated with the real calibration (DLT)")
    import torch

    from flex2anim.model.checkpoint import load_flex_model

    model = load_flex_model(None, torch.device("cpu"))
    delay = float(np.mean([d for d, _ in delays]))  # MediaPipe's behind OpenPose's, frames (section 4)
    lag = int(round(delay))
    calibration = read_calibration(next((demo_folder() / "S00_Calibration").glob("*.toml")))
    trc = read_trc(next(p for p in sorted((TRIAL / "pose-3d").glob("*.trc")) if "filt" not in p.name))
    reference = limb_reference(trc)
    def in_calibration_frames(keypoints: dict[str, np.ndarray]) -> np.ndarray:
        return np.stack([keypoints_to_input_joints(to_openpose_pixels(keypoints[c], *mapping[c]), "mediapipe33")
                         for c in CAMERAS])

    openpose_joints = np.stack([keypoints_to_input_joints(v.keypoints, "body25b") for v in openpose.views])
    for label, joints, sizes, calibrated in (
        ("OpenPose pose-associated", openpose_joints, [(v.width, v.height) for v in openpose.views], openpose_joints),
        ("MediaPipe on the videos, swaps undone", np.stack([keypoints_to_input_joints(detections[c], "mediapipe33")
                                                            for c in CAMERAS]), [probe_video(p).width for p in videos],
         in_calibration_frames(detections)),
        ("MediaPipe on the videos, as it is", np.stack([keypoints_to_input_joints(raw[c], "mediapipe33") for c in CAMERAS]),
         [probe_video(p).width for p in videos], in_calibration_frames(raw)),
    ):
        if label.startswith("MediaPipe"):
            sizes = [(w, 1920) for w in sizes]
        frames = min(joints.shape[1], len(reference))
        widths = np.array([s[0] for s in sizes], dtype=float)
        heights = np.array([s[1] for s in sizes], dtype=float)
        raw_pa = limb_scores(flex_limb_points(model, joints[:, :frames], widths, heights, openpose.fps)[0],
                             reference[:frames], calibration)[0]
        refined, result = flex_refined_limb_points(model, joints[:, :frames], widths, heights, openpose.fps)
        refined_pa = limb_scores(refined, reference[:frames], calibration)[0]
        world = triangulate_calibrated(calibrated[:, :frames], calibration)
        dlt_pa = limb_scores(calibration.to_camera(world[:, LIMB_INPUT]), reference[:frames], calibration)[0]
        print(f"  {label}: network alone {raw_pa:.1f} mm, refined {refined_pa:.1f} mm "
              f"({'kept' if result.refined else 'rejected'}; {frames} frames); DLT with the real calibration {dlt_pa:.1f} mm")
        if label.startswith("MediaPipe") and lag > 0:
            # The reference is in OpenPose's time base, which MediaPipe's detections trail (section 4).
            shifted = limb_scores(refined[:, lag:], reference[:frames - lag], calibration)[0]
            print(f"    refined, each frame against the reference {lag} frame{'s' if lag > 1 else ''} earlier "
                  f"(MediaPipe's mean delay {delay:.2f} frames, rounded): {shifted:.1f} mm")


if __name__ == "__main__":
    main()
