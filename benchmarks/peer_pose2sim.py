"""Pose2Sim, the open peer, and flex2anim on the same inputs, side by side (issue 14).

Pose2Sim (``pose2sim`` 0.10.49 from PyPI, which brings OpenSim 4.6) runs in a virtual environment
of its own that this script creates once under a cache folder outside the repository
(``$FLEX2ANIM_PEER_CACHE``, else ``$XDG_CACHE_HOME/flex2anim`` or ``~/.cache/flex2anim``); it is
never a dependency of flex2anim.  Its steps are run by ``benchmarks/pose2sim_steps.py`` with that
environment's interpreter; flex2anim runs through its command line (``flex2anim run``), refined
(the default) and raw (``--no-refine``).  Both are timed as whole processes (start-up included);
peak memory is the largest resident set of the process and its children.

* **Real**: the shipped Pose2Sim demo, balancing trial (4 cameras, 100 frames at 60 fps), copied
  to a temporary folder and set up as Pose2Sim 0.10.49 needs (its own ``Config.toml`` template
  with BODY_25B, 60 fps, no figures, no marker augmentation; the calibration folder copied into
  the participant folder; the shipped ``pose-associated``/``pose-3d`` left out); the shared data
  is never modified.  Pose2Sim: person association, triangulation, filtering, OpenSim scaling and
  IK.  flex2anim: the same raw detections (``pose/``) to BVH + NPZ (of the calibration file it
  reads only the image size, as ``flex2anim run`` does on a Pose2Sim trial).  flex2anim's limb
  joints are scored against the Pose2Sim triangulation made here (the calibrated reference), in
  each camera's frame (:mod:`flex2anim.evaluation.pose2sim`).
* **Synthetic, with ground truth**: held-out (validation-split) mocap clips on random bodies seen
  by 4 static virtual cameras of the training sampler (``flex2anim.data``; one 1920 x 1080 image
  size for the rig), detector-like 2D noise, written as OpenPose JSON folders (the 17 Human3.6M
  joints).  Pose2Sim gets each trial with a calibration file: exact, and perturbed by 1, 2, 3 %
  (:mod:`flex2anim.evaluation.camera_perturbation`, one draw per camera and clip, the same draw at
  every size); it runs person association, triangulation and filtering (its 3D output; OpenSim
  needs its own marker set), with its default settings and with its camera rejection switched off
  (:data:`PEER_SETTINGS`).  flex2anim gets the same folders with no calibration at all (image
  size and frame rate only).  MPJPE (root-relative, protocol #1) and PA-MPJPE over the 17 joints
  in every camera's frame: Pose2Sim's world points are taken to the camera frames through the
  calibration it was given (as the DLT baselines of ``flex2anim eval`` are); flex2anim's are in
  the camera frames already.

    python benchmarks/peer_pose2sim.py [--clips 4] [--frames 64] [--seed 0] [--quick]

Prints the tables and writes them, with the command and the machine, to ``--results`` (default
``benchmarks/results/peer_pose2sim.json``), which ``benchmarks/make_benchmarks_doc.py`` puts in
``docs/benchmarks.md``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from flex2anim.atomic import atomic_write  # noqa: E402
from flex2anim.errors import InputError  # noqa: E402
from flex2anim.evaluation import metrics  # noqa: E402
from flex2anim.evaluation.pose2sim import (  # noqa: E402
    CALIBRATION_FROM_TRC, LIMB_INPUT, Calibration, limb_reference, limb_scores, read_calibration, read_trc,
    shared_folder, write_calibration,
)
from flex2anim.evaluation.report import markdown_table  # noqa: E402

PEER = "pose2sim==0.10.49"
STEPS_REAL = ("personAssociation", "triangulation", "filtering", "kinematics")
STEPS_SYNTHETIC = ("personAssociation", "triangulation", "filtering")
STEP_NAMES = {"personAssociation": "association", "triangulation": "triangulation", "filtering": "filtering",
              "kinematics": "OpenSim scaling + IK"}
SIGMAS = (0.0, 0.01, 0.02, 0.03)
#: Pose2Sim settings of the synthetic part: (name, overrides). Its defaults drop a camera whose
#: reprojection error passes 20 px (association) or 15 px (triangulation); "no camera dropped"
#: raises both thresholds out of reach, for a calibration known to be off.
NO_DROP = 1.0e4
PEER_SETTINGS: tuple[tuple[str, dict], ...] = (
    ("defaults", {}),
    ("no camera dropped", {
        "personAssociation": {"single_person": {"reproj_error_threshold_association": NO_DROP}},
        "triangulation": {"reproj_error_threshold_triangulation": NO_DROP},
    }),
)
#: flex2anim variants: (name, extra ``flex2anim run`` arguments).
FLEX_VARIANTS: tuple[tuple[str, tuple[str, ...]], ...] = (("raw", ("--no-refine",)), ("refined", ()))
#: The synthetic rig's image size (width, height), pixels.
IMAGE_SIZE = (1920, 1080)
#: Pose2Sim marker names of the 17 Human3.6M joints, in ``skeleton.H36M_NAMES`` order.
H36M_MARKERS = (
    "Hip", "RHip", "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle", "Spine", "Thorax", "Neck", "HeadTop",
    "LShoulder", "LElbow", "LWrist", "RShoulder", "RElbow", "RWrist",
)
#: Parent of each of :data:`H36M_MARKERS` (-1: the root), for Pose2Sim's skeleton tree.
H36M_PARENTS = (-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 9, 8, 11, 12, 8, 14, 15)
#: The real trial's overrides of Pose2Sim's template (the issue's manual set-up).
REAL_CONFIG = {
    "pose": {"pose_model": "BODY_25B"}, "project": {"frame_rate": 60},
    "filtering": {"display_figures": False}, "kinematics": {"use_augmentation": False},
}


@dataclass(frozen=True)
class Measured:
    """A finished process: wall time (s) and peak resident memory (MiB) of it and its children."""

    seconds: float
    peak_mib: float


def cache_folder() -> Path:
    """Where the peer's virtual environment lives (outside the repository)."""
    if os.environ.get("FLEX2ANIM_PEER_CACHE"):
        return Path(os.environ["FLEX2ANIM_PEER_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "flex2anim"


def measure(command: list[str], log: Path, cwd: Path | None = None, env: dict[str, str] | None = None) -> Measured:
    """Run ``command`` (output to ``log``); its wall time and peak memory. A failure raises
    ``RuntimeError`` with the end of the log."""
    with log.open("w") as out:
        start = time.perf_counter()
        process = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, cwd=cwd, env=env)
        _, status, usage = os.wait4(process.pid, 0)
        seconds = time.perf_counter() - start
    process.returncode = os.waitstatus_to_exitcode(status)
    if process.returncode != 0:
        tail = "\n".join(log.read_text(errors="replace").splitlines()[-15:])
        raise RuntimeError(f"{shlex.join(command[:4])} ... exited with {process.returncode}:\n{tail}")
    return Measured(seconds, usage.ru_maxrss / 1024.0)


def peer_python(cache: Path) -> tuple[Path, float]:
    """The interpreter of the peer's environment (created when missing) and the seconds it took."""
    venv = cache / PEER.replace("==", "-")
    python = venv / "bin" / "python"
    done = venv / ".installed"
    if done.is_file() and python.is_file():
        return python, 0.0
    print(f"creating {venv} with {PEER} (once; about 2 GB)", file=sys.stderr)
    start = time.perf_counter()
    shutil.rmtree(venv, ignore_errors=True)
    venv.parent.mkdir(parents=True, exist_ok=True)
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    subprocess.run([str(python), "-m", "pip", "install", "--quiet", PEER], check=True)
    done.write_text(PEER + "\n")
    return python, time.perf_counter() - start


def peer_env() -> dict[str, str]:
    """The environment of the peer's processes: no flex2anim paths, no display."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    env.update(MPLBACKEND="Agg", QT_QPA_PLATFORM="offscreen")
    return env


def run_pose2sim(
    python: Path, configs: list[dict], trials: list[Path], steps: tuple[str, ...], work: Path
) -> tuple[Measured, list[dict]]:
    """Pose2Sim's ``steps`` on ``trials`` in one process of the peer's environment: the process,
    and the seconds of each step of each trial."""
    job, result = work / "job.json", work / "result.json"
    job.write_text(json.dumps({"configs": configs, "trials": [str(t) for t in trials], "steps": list(steps)}))
    runner = REPO / "benchmarks" / "pose2sim_steps.py"
    run = measure([str(python), str(runner), str(job), str(result)], work / "pose2sim.log", env=peer_env())
    report = json.loads(result.read_text())
    if report["version"] != PEER.split("==")[1]:
        raise RuntimeError(f"the peer environment has pose2sim {report['version']}, not {PEER}")
    return run, report["seconds"]


def run_flex2anim(inputs: list[Path], outputs: list[str], extra: tuple[str, ...], log: Path) -> Measured:
    """``flex2anim run`` (this checkout, CPU) on ``inputs``."""
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    command = [sys.executable, "-m", "flex2anim", "run", *map(str, inputs), *outputs, "--device", "cpu", *extra]
    return measure(command, log, env=env)


def _trc(folder: Path, filtered: bool) -> Path:
    """The (un)filtered TRC file Pose2Sim wrote in ``folder``."""
    found = sorted(p for p in folder.glob("*.trc") if ("filt" in p.name) == filtered)
    if not found:
        raise RuntimeError(f"Pose2Sim wrote no {'filtered' if filtered else 'unfiltered'} TRC in {folder}")
    return found[0]


# ----------------------------------------------------------------------------------------- real


def prepare_demo(demo: Path, work: Path) -> tuple[Path, Path]:
    """A writable copy of the demo set up for Pose2Sim 0.10.49; (balancing trial, calibration file)."""
    session = work / "demo"
    shutil.copytree(demo, session, ignore=shutil.ignore_patterns("pose-associated", "pose-3d"),
                    copy_function=shutil.copyfile)
    for folder, _, _ in os.walk(session):
        os.chmod(folder, 0o755)
    calibration = next(p for p in session.iterdir() if p.is_dir() and "calib" in p.name.lower())
    participant = next(p for p in session.iterdir() if p.is_dir() and (p / "Config.toml").is_file() and p != calibration)
    shutil.copytree(calibration, participant / calibration.name, copy_function=shutil.copyfile)
    trial = next(p for p in sorted(participant.iterdir()) if "balancing" in p.name.lower())
    return trial, next((participant / calibration.name).glob("*.toml"))


def real_rows(python: Path, demo: Path, work: Path) -> list[dict]:
    """Time and memory of both tools on the balancing trial; flex2anim against Pose2Sim."""
    trial, calibration_file = prepare_demo(demo, work)
    configs = [
        {"path": str(trial.parent / "Config.toml"), "template": True, "values": [REAL_CONFIG]},
        {"path": str(trial / "Config.toml"), "template": False, "values": []},
    ]
    print("real: Pose2Sim on the balancing trial", file=sys.stderr)
    peer, (steps,) = run_pose2sim(python, configs, [trial], STEPS_REAL, work)
    trc = read_trc(_trc(trial / "pose-3d", filtered=False))
    reference = limb_reference(trc)
    calibration = read_calibration(calibration_file)
    runs = ", ".join(f"{STEP_NAMES[step]} {seconds:.1f} s" for step, seconds in steps.items())
    rows = [{"tool": "Pose2Sim 0.10.49", "runs": runs,
             "seconds": peer.seconds, "peak_mib": peer.peak_mib, "pa_mpjpe": None, "mpjpe": None}]
    for name, extra in FLEX_VARIANTS:
        print(f"real: flex2anim ({name})", file=sys.stderr)
        out = work / f"flex_{name}"
        run = run_flex2anim([trial / "pose"], ["-o", str(out / "trial.bvh"), "-o", str(out / "trial.npz"), "--fps", "60"],
                            extra, work / f"flex_{name}.log")
        joints = np.load(out / "trial.npz")["joints_camera"][..., LIMB_INPUT, :]
        pred = np.full(joints.shape[:1] + reference.shape, np.nan)  # on the reference's frames
        rows_seen = np.flatnonzero((trc.frames >= 0) & (trc.frames < joints.shape[1]))
        pred[:, rows_seen] = joints[:, trc.frames[rows_seen]]
        pa, mpjpe = limb_scores(pred, reference, calibration)
        rows.append({"tool": f"flex2anim, {name}", "runs": "raw detections to BVH + NPZ",
                     "seconds": run.seconds, "peak_mib": run.peak_mib, "pa_mpjpe": pa, "mpjpe": mpjpe})
    return rows


# ------------------------------------------------------------------------------------ synthetic


def h36m_tree() -> dict:
    """Pose2Sim's skeleton tree (anytree dict) of :data:`H36M_MARKERS`; ids = keypoint order."""
    nodes = [{"name": name, "id": i, "children": []} for i, name in enumerate(H36M_MARKERS)]
    for i, parent in enumerate(H36M_PARENTS):
        if parent >= 0:
            nodes[parent]["children"].append(nodes[i])
    return nodes[0]


def synthetic_config(fps: float) -> dict:
    """Overrides of Pose2Sim's template for a synthetic trial (H36M keypoints, no plots or C3D)."""
    return {
        "project": {"frame_rate": fps, "frame_range": "all", "multi_person": False},
        "pose": {"pose_model": "H36M_17", "H36M_17": h36m_tree()},
        "triangulation": {"make_c3d": False, "show_interp_indices": False},
        "filtering": {"display_figures": False, "save_filt_plots": False, "make_c3d": False},
    }


def draw_samples(data: list[Path], count: int, frames: int, seed: int, noise: float) -> tuple[list[str], list[dict]]:
    """(clip names, samples): one sample of each of ``count`` validation clips, 4 static cameras."""
    from flex2anim.data.cameras import CameraConfig
    from flex2anim.data.sample import SampleConfig, make_sample
    from flex2anim.evaluation.mocap_eval import load_clips, select_clip_files

    files = select_clip_files(data, count, seed)
    config = SampleConfig(window=frames, fps=30.0, views=4, noise=noise, moving=0.0, mirror_prob=0.0,
                          cameras=CameraConfig(resolutions=(IMAGE_SIZE + (1.0,),)))
    clips = load_clips(files)
    samples = [make_sample(clip, np.random.default_rng([seed, i]), config) for i, clip in enumerate(clips)]
    return [f.name.split(".")[0] for f in files], samples


def sample_calibration(sample: dict, sigma: float, rng: np.random.Generator) -> Calibration:
    """The sample's static cameras as a calibration, perturbed by ``sigma`` (0 = exact)."""
    from flex2anim.evaluation.camera_perturbation import perturb_cameras
    from flex2anim.triangulation import intrinsics_matrix

    rotations = np.asarray(sample["camera_rotations"], dtype=np.float64)[:, 0]
    centres = np.asarray(sample["camera_centres"], dtype=np.float64)[:, 0]
    noisy = perturb_cameras(rotations, centres, np.asarray(sample["root_world"], dtype=np.float64).mean(0), sigma, rng)
    focal = np.asarray(sample["focal_px"], dtype=np.float64)[:, 0]
    matrices = intrinsics_matrix(focal, np.asarray(sample["principal_px"], dtype=np.float64))
    names = [f"cam_{k + 1:02d}" for k in range(len(matrices))]
    return Calibration.from_poses(names, matrices, noisy.world_from_camera, noisy.centres)


def write_views(folder: Path, keypoints: np.ndarray) -> None:
    """``(K, T, 17, 3)`` keypoints as OpenPose folders ``folder/camNN_json``."""
    from flex2anim.keypoints.openpose import write_camera_folder

    for k, view in enumerate(keypoints):
        write_camera_folder(folder / f"cam{k + 1:02d}_json", view, f"cam{k + 1:02d}")


def pose2sim_points(trc_path: Path, calibration: Calibration, frames: int) -> np.ndarray:
    """``(K, T, 17, 3)`` Pose2Sim's H36M markers in the frames of the cameras it was given (NaN
    where it gave nothing)."""
    trc = read_trc(trc_path)
    world = trc.positions[:, [trc.names.index(m) for m in H36M_MARKERS]] @ CALIBRATION_FROM_TRC.T
    points = np.full((frames, len(H36M_MARKERS), 3), np.nan)
    keep = (trc.frames >= 0) & (trc.frames < frames)
    points[trc.frames[keep]] = world[keep]
    return calibration.to_camera(points)


def scores(pred: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """MPJPE, PA-MPJPE (mm) and missing joints (%) of ``(S, K, T, 17, 3)`` points."""
    return {"mpjpe": metrics.mpjpe(pred, truth), "pa_mpjpe": metrics.pa_mpjpe(pred, truth),
            "missing": float(100.0 * np.mean(~np.isfinite(pred).all(-1)))}


def synthetic_rows(
    python: Path, data: list[Path], work: Path, count: int, frames: int, seed: int, noise: float
) -> tuple[list[str], list[dict]]:
    """Pose2Sim with exact and perturbed calibrations, flex2anim without: scores and time per clip."""
    from flex2anim.evaluation.suite import gt_points

    names, samples = draw_samples(data, count, frames, seed, noise)
    truth = np.stack([gt_points(s)[:, :, : metrics.NUM_H36M] for s in samples])
    keypoints = [np.asarray(s["keypoints_px"], dtype=np.float64)[:, :, : metrics.NUM_H36M] for s in samples]
    for name, views in zip(names, keypoints):
        write_views(work / "flex" / name, views)
    rows = []
    for (setting, overrides), sigma in itertools.product(PEER_SETTINGS, SIGMAS):
        print(f"synthetic: Pose2Sim ({setting}), calibration {sigma:.0%} off, {len(samples)} clips", file=sys.stderr)
        folder = work / f"pose2sim_{len(rows)}"
        trials, configs, calibrations = [], [], []
        for i, (name, sample, views) in enumerate(zip(names, samples, keypoints)):
            trial = folder / name
            write_views(trial / "pose", views)
            (trial / "calibration").mkdir(parents=True)
            calibration = sample_calibration(sample, sigma, np.random.default_rng([seed, i]))
            write_calibration(trial / "calibration" / "Calib.toml", calibration, np.tile(IMAGE_SIZE, (len(views), 1)))
            configs.append({"path": str(trial / "Config.toml"), "template": True, "values": [synthetic_config(30.0), overrides]})
            trials.append(trial)
            calibrations.append(calibration)
        run, _ = run_pose2sim(python, configs, trials, STEPS_SYNTHETIC, folder)
        pred = np.stack([pose2sim_points(_trc(t / "pose-3d", filtered=True), c, frames) for t, c in zip(trials, calibrations)])
        label = "exact" if sigma == 0 else f"±{round(sigma * 100)} %"
        rows.append({"method": f"Pose2Sim 0.10.49, {setting}", "calibration": label, **scores(pred, truth),
                     "seconds_per_clip": run.seconds / len(samples)})
    for variant, extra in FLEX_VARIANTS:
        print(f"synthetic: flex2anim ({variant}), {len(samples)} clips", file=sys.stderr)
        out = work / f"flex_out_{variant}"
        args = ["--out-dir", str(out), "--format", "npz", "--layout", "h36m17", "--fps", "30",
                "--width", str(IMAGE_SIZE[0]), "--height", str(IMAGE_SIZE[1])]
        run = run_flex2anim([work / "flex" / n for n in names], args, extra, work / f"flex_{variant}.log")
        pred = np.stack([np.load(out / f"{n}.npz")["joints_camera"] for n in names])
        rows.append({"method": f"flex2anim, {variant}", "calibration": "none", **scores(pred, truth),
                     "seconds_per_clip": run.seconds / len(samples)})
    return names, rows


# ------------------------------------------------------------------------------------- report


def _mm(value: float | None) -> str:
    return "–" if value is None or not np.isfinite(value) else f"{value:.1f}"


def verdict(rows: list[dict], metric: str) -> str:
    """Where each tool wins on ``metric``: the smallest calibration error at which the default
    flex2anim (refined) beats each Pose2Sim setting, from the synthetic rows."""
    flex = next(r for r in reversed(rows) if r["method"].startswith("flex2anim"))
    parts = []
    for setting, _ in PEER_SETTINGS:
        peer = [r for r in rows if r["method"].endswith(setting)]
        exact = peer[0]
        worse = next((r["calibration"] for r in peer if r[metric] > flex[metric]), None)
        if worse is None:
            when = f"Pose2Sim stays ahead up to {peer[-1]['calibration']}"
        elif worse == "exact":
            when = "flex2anim wins even against the exact calibration"
        else:
            when = f"flex2anim wins once the calibration is {worse} off"
        parts.append(f"Pose2Sim ({setting}) {exact[metric]:.1f} mm with the exact calibration, {when}")
    return f"{flex['method']} {flex[metric]:.1f} mm with no calibration; " + "; ".join(parts)


def render_markdown(results: dict) -> str:
    """The results file as a Markdown section (for ``docs/benchmarks.md``)."""
    syn = results["synthetic"]
    real = markdown_table(
        ["Tool", "What runs", "Wall time (s)", "Peak memory (MiB)", "PA-MPJPE vs Pose2Sim (mm)",
         "MPJPE vs Pose2Sim, hip-relative (mm)"],
        [[r["tool"], r["runs"], f"{r['seconds']:.1f}", f"{r['peak_mib']:.0f}", _mm(r["pa_mpjpe"]), _mm(r["mpjpe"])]
         for r in results["real"]],
    )
    synthetic = markdown_table(
        ["Method", "Calibration given", "MPJPE (mm)", "PA-MPJPE (mm)", "Missing (%)", "Time per clip (s)"],
        [[r["method"], r["calibration"], _mm(r["mpjpe"]), _mm(r["pa_mpjpe"]), f"{r['missing']:.1f}",
          f"{r['seconds_per_clip']:.1f}"]
         for r in syn["rows"]],
    )
    machine = results["machine"]
    install = results["install_seconds"]
    return (
        f"```\n{results['command']}\n```\n\n"
        f"Finished {results['date']} (checkout {results.get('commit', 'unknown')}) on {machine['cpu']} ({machine['cores']} cores usable, load average "
        f"{machine['load']} at start), {results['seconds']:.0f} s in all"
        + (f" (of which {install:.0f} s creating Pose2Sim's environment)" if install else "") + ".\n\n"
        "**Real: the Pose2Sim demo, balancing trial** (4 cameras, 100 frames at 60 fps, the same raw OpenPose "
        "BODY_25B detections for both; whole processes, start-up included; flex2anim's 12 limb joints against "
        "Pose2Sim's triangulation with the real calibration):\n\n"
        f"{real}\n\n"
        f"**Synthetic, with ground truth**: {len(syn['clips'])} held-out clips ({', '.join(syn['clips'])}), "
        f"{syn['frames']} frames at 30 fps, 4 static virtual cameras ({IMAGE_SIZE[0]} x {IMAGE_SIZE[1]}), "
        f"detector-like 2D noise (level {syn['noise']:g}), seed {syn['seed']}; 17 Human3.6M joints; missing = "
        "joint positions a method gave nothing for (Pose2Sim's filtered output ends one frame early); time per "
        "clip = one process over all clips divided by their number:\n\n"
        f"{synthetic}\n\n"
        f"MPJPE: {verdict(syn['rows'], 'mpjpe')}.  \nPA-MPJPE: {verdict(syn['rows'], 'pa_mpjpe')}.\n"
    )


def machine() -> dict[str, str]:
    """CPU, usable cores and load average now (``make_benchmarks_doc.machine_description``)."""
    from make_benchmarks_doc import machine_description

    rows = dict(machine_description())
    return {"cpu": rows["CPU"], "cores": rows["Cores (logical / usable by this process)"].split(" / ")[1],
            "load": rows["Load average at start (1, 5, 15 min)"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--clips", type=int, default=4, help="held-out mocap clips of the synthetic part")
    parser.add_argument("--frames", type=int, default=64, help="frames per synthetic clip (30 fps)")
    parser.add_argument("--noise", type=float, default=1.0, help="detector noise level of the 2D (0 = exact)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="1 clip of 48 frames (a smoke test)")
    parser.add_argument("--results", type=Path, default=REPO / "benchmarks" / "results" / "peer_pose2sim.json")
    args = parser.parse_args()
    clips, frames = (1, 48) if args.quick else (args.clips, args.frames)

    start = time.perf_counter()
    data = [shared_folder() / "data" / "mocap" / name for name in ("bandai", "reactidle")]
    demo = shared_folder() / "data" / "pose2sim_demo"
    for folder in (demo, *data):
        if not folder.is_dir():
            raise InputError("shared data folder not found (set FLEX2ANIM_SHARED)", folder)
    info = machine()
    python, install = peer_python(cache_folder())
    with tempfile.TemporaryDirectory(prefix="flex2anim-peer-") as tmp:
        work = Path(tmp)
        (work / "real").mkdir()
        real = real_rows(python, demo, work / "real")
        (work / "synthetic").mkdir()
        names, rows = synthetic_rows(python, data, work / "synthetic", clips, frames, args.seed, args.noise)
    shown = ["python", "benchmarks/peer_pose2sim.py", *sys.argv[1:]]
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True)
    results = {
        "command": " ".join(shlex.quote(a) for a in shown if a),
        "commit": commit.stdout.strip() or "unknown",
        "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "machine": info,
        "seconds": time.perf_counter() - start,
        "install_seconds": install,
        "real": real,
        "synthetic": {"clips": names, "frames": frames, "noise": args.noise, "seed": args.seed, "rows": rows},
    }
    with atomic_write(args.results, "w") as handle:
        json.dump(results, handle, indent=1)
    print(render_markdown(results))
    print(f"\nwrote {args.results}", file=sys.stderr)


if __name__ == "__main__":
    try:
        main()
    except InputError as error:
        print(f"flex2anim: error: {error}", file=sys.stderr)
        sys.exit(2)
