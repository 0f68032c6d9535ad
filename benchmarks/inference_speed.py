"""Speed and memory of `flex2anim run` (a benchmark, not a test; prints its figures).

1. Whole process: ``flex2anim run`` on a 4-view clip (default 1,000 frames) to BVH + GLB, timed
   with ``subprocess`` (start-up and imports included), with the refinement (the default) and
   with ``--no-refine``, and the start-up alone.
2. Network forward: frames per second of one 4-view clip on the chosen device.
3. Long clip: a 100,000-frame 4-view clip through the library pipeline (chunked inference, the
   refinement in windows with a time budget, alignment, clean-up, BVH) in a child process; peak
   memory from ``resource.getrusage``.

The clip is the shipped example (``examples/pose2sim_balancing.json``) played back and forth to
the wanted length, or a synthetic walking T-pose if the example is missing.  The model is
``--model``, else the shipped one, else a randomly initialised network of the default
configuration (same speed, meaningless motion; the output says so).

Usage::

    python benchmarks/inference_speed.py [--model PATH] [--frames 1000] [--long-frames 100000] [--skip-long]
    python benchmarks/inference_speed.py --write-clip clip.json   # the 1,000-frame clip alone
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "pose2sim_balancing.json"

_LONG_CHILD = r"""
import json, resource, sys, time
import numpy as np, torch
from exporters import write_motion
from flex2anim.inference import RunOptions, reconstruct_joints
from flex2anim.model.checkpoint import load_flex_model
from flex2anim.refine import RefineOptions
start = time.perf_counter()
data = np.load(sys.argv[1])
model = load_flex_model(sys.argv[2], torch.device("cpu"))
budget = float(sys.argv[4])
options = RunOptions(refine=RefineOptions(time_budget=budget) if budget > 0 else None)
result = reconstruct_joints(model, data["joints"], data["widths"], data["heights"],
                            tuple(f"cam{k}" for k in range(len(data["widths"]))), float(data["fps"]), options)
write_motion(result.motion, sys.argv[3], units="cm")
print(json.dumps({"seconds": time.perf_counter() - start,
                  "max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}))
"""


def _ping_pong(frames: int, length: int) -> np.ndarray:
    """Frame indices ``0, 1, ..., n-1, n-2, ..., 0, 1, ...`` of length ``length``."""
    cycle = np.concatenate([np.arange(frames), np.arange(frames - 2, 0, -1)]) if frames > 1 else np.zeros(1, int)
    return cycle[np.arange(length) % len(cycle)]


def _source_clip():
    """The shipped example clip, or a synthetic 4-view walk."""
    from flex2anim.keypoints import KeypointClip, View, load_keypoints
    from flex2anim.kinematics import rest_positions
    from flex2anim.skeleton import H36M_INDICES, Skeleton

    if EXAMPLE.is_file():
        return load_keypoints(EXAMPLE), "examples/pose2sim_balancing.json"
    points = rest_positions(Skeleton.from_bone_lengths())[list(H36M_INDICES)]
    views = []
    for k in range(4):
        t = np.linspace(0, 1, 200)[:, None, None]
        cam = (points - points[0]) * [1.0, -1.0, -1.0] + [0.0, 0.2, 4.0 + 0.5 * k] + t * [0.6, 0.0, 0.0]
        pix = 1500.0 * cam[..., :2] / cam[..., 2:] + [540.0, 960.0]
        keypoints = np.concatenate([pix, np.full(pix.shape[:-1] + (1,), 0.9)], axis=-1)
        views.append(View(name=f"cam{k}", width=1080, height=1920, keypoints=keypoints))
    return KeypointClip(fps=60.0, layout="h36m17", views=tuple(views), source="synthetic"), "synthetic walk"


def _resampled(clip, length: int):
    from dataclasses import replace

    index = _ping_pong(clip.num_frames, length)
    return replace(clip, views=tuple(replace(view, keypoints=view.keypoints[index]) for view in clip.views))


def _model_path(given: str | None, folder: Path) -> tuple[str, str]:
    from flex2anim.model import FlexNet, default_model_path, save_model

    if given:
        return given, given
    if default_model_path().is_file():
        return str(default_model_path()), "shipped model"
    path = folder / "untrained.pt"
    save_model(path, FlexNet())
    return str(path), "UNTRAINED default-config network (speed only)"


def _time_process(command: list[str], repeats: int) -> tuple[list[float], list[float]]:
    """Wall-clock and CPU (user + system) seconds of each of ``repeats`` runs of ``command``."""
    walls, cpus = [], []
    for _ in range(repeats):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.perf_counter()
        subprocess.run(command, check=True, capture_output=True)
        walls.append(time.perf_counter() - start)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    return walls, cpus


def _forward_fps(model_path: str, frames: int, views: int, device: str) -> float:
    import torch

    from flex2anim.inference import resolve_device
    from flex2anim.model.checkpoint import load_flex_model

    torch_device = resolve_device(device)
    model = load_flex_model(model_path, torch_device)
    inputs = torch.randn(1, views, frames, 60, device=torch_device)
    mask = torch.ones(1, views, dtype=torch.bool, device=torch_device)
    best = float("inf")
    with torch.inference_mode():
        model(inputs, mask)
        for _ in range(3):
            if torch_device.type == "cuda":
                torch.cuda.synchronize()
            start = time.perf_counter()
            model(inputs, mask)
            if torch_device.type == "cuda":
                torch.cuda.synchronize()
            best = min(best, time.perf_counter() - start)
    return frames / best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", help="model file (default: shipped, else untrained)")
    parser.add_argument("--frames", type=int, default=1000, help="frames of the whole-process clip")
    parser.add_argument("--long-frames", type=int, default=100_000, help="frames of the memory clip")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--skip-long", action="store_true", help="skip the long-clip memory run")
    parser.add_argument("--write-clip", metavar="PATH",
                        help="only write the whole-process clip (project JSON) to PATH, to time `flex2anim run` on it by hand")
    parser.add_argument("--long-refine-time", type=float, default=120.0,
                        help="refinement time budget of the long clip, seconds (0: no refinement)")
    args = parser.parse_args()

    from flex2anim.keypoints import to_input_joints, write_project_json

    if args.write_clip:
        write_project_json(_resampled(_source_clip()[0], args.frames), args.write_clip)
        return
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        model_path, model_label = _model_path(args.model, folder)
        source, source_label = _source_clip()
        clip = _resampled(source, args.frames)
        clip_path = folder / "clip.json"
        write_project_json(clip, clip_path)
        print(f"model: {model_label}; clip: {source_label}, {clip.num_views} views x {args.frames} frames; "
              f"torch threads: {os.environ.get('OMP_NUM_THREADS', 'default')}; CPUs: {os.cpu_count()}")

        startup = _time_process([sys.executable, "-m", "flex2anim", "--version"], args.repeats)
        imports = _time_process([sys.executable, "-c", "import flex2anim.commands.run, flex2anim.inference, "
                                 "flex2anim.keypoints, flex2anim.model, exporters.bvh, exporters.gltf"], args.repeats)
        command = [sys.executable, "-m", "flex2anim", "run", str(clip_path), "-o", str(folder / "out.bvh"),
                   "-o", str(folder / "out.glb"), "--model", model_path, "--device", args.device]
        run = _time_process(command, args.repeats)
        raw = _time_process(command + ["--no-refine"], args.repeats)
        print(f"load average: {os.getloadavg()[0]:.1f} (wall times include waiting for a busy CPU; CPU times do not)")
        print(f"start-up (flex2anim --version): wall {min(startup[0]):.2f} s, CPU {min(startup[1]):.2f} s; "
              f"imports of run: wall {min(imports[0]):.2f} s, CPU {min(imports[1]):.2f} s")
        print(f"whole process, {args.frames} frames to BVH + GLB, refined: wall best {min(run[0]):.2f} s, "
              f"median {statistics.median(run[0]):.2f} s; CPU best {min(run[1]):.2f} s (target <= 6 s)")
        print(f"whole process, {args.frames} frames to BVH + GLB, --no-refine: wall best {min(raw[0]):.2f} s, "
              f"median {statistics.median(raw[0]):.2f} s; CPU best {min(raw[1]):.2f} s")

        for frames in (args.frames, 4096):
            fps = _forward_fps(model_path, frames, clip.num_views, args.device)
            print(f"network forward, {clip.num_views} views x {frames} frames: {fps:,.0f} frames/s (target >= 5,000)")

        if not args.skip_long:
            long_clip = _resampled(source, args.long_frames)
            arrays = folder / "long.npz"
            np.savez(arrays, joints=to_input_joints(long_clip), fps=long_clip.fps,
                     widths=np.array([v.width for v in long_clip.views], dtype=float),
                     heights=np.array([v.height for v in long_clip.views], dtype=float))
            del long_clip
            result = subprocess.run([sys.executable, "-c", _LONG_CHILD, str(arrays), model_path, str(folder / "long.bvh"),
                                     str(args.long_refine_time)], check=True, capture_output=True, text=True)
            figures = json.loads(result.stdout.strip().splitlines()[-1])
            refinement = f"refinement budget {args.long_refine_time:.0f} s" if args.long_refine_time > 0 else "no refinement"
            print(f"long clip, {args.long_frames:,} frames x {clip.num_views} views (inference + {refinement} + clean-up + BVH): "
                  f"{figures['seconds']:.1f} s, peak memory {figures['max_rss_mb']:,.0f} MB (target <= 2,048 MB)")


if __name__ == "__main__":
    main()
