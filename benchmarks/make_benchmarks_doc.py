"""Regenerate ``docs/benchmarks.md``: the machine, the accuracy tables of ``flex2anim eval`` (with
the Pose2Sim real recording), the side-by-side with Pose2Sim itself (from the results file of
``benchmarks/peer_pose2sim.py``) and the figures the other benchmark scripts print.

Every number in the generated page comes from a command this script runs, except the Pose2Sim
side-by-side, read from the results file its script wrote (the command and date are shown with
it); each command is shown above its output so that anyone can rerun it.  A missing or failing
benchmark script is reported as such instead of its figures.

    python benchmarks/make_benchmarks_doc.py [--clips 8] [--views 2,4] [--quick] [--out docs/benchmarks.md]
        [--eval-dir DIR]   # reuse the report of an evaluation already run with the command shown
    python benchmarks/make_benchmarks_doc.py --only "Videos in"   # one of "Other benchmarks" again, in place
                                                                 # (the page names it at the top)
    python benchmarks/make_benchmarks_doc.py --peer-only          # the Pose2Sim side-by-side again from its
                                                                 # results file, in place (named at the top too)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from flex2anim.atomic import atomic_write  # noqa: E402
from flex2anim.evaluation.pose2sim import shared_folder  # noqa: E402


@dataclass(frozen=True)
class Benchmark:
    """A benchmark script run as a subprocess: its owner's topic, arguments and time limit (s)."""

    title: str
    script: str
    args: tuple[str, ...]
    timeout: float


def machine_description() -> list[tuple[str, str]]:
    """(item, value) rows: CPU model, cores, RAM, OS, Python and library versions, GPU."""
    import numpy
    import scipy
    import torch

    cpu = platform.processor() or "unknown"
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    memory = "unknown"
    meminfo = Path("/proc/meminfo")
    if meminfo.is_file():
        for line in meminfo.read_text().splitlines():
            if line.startswith("MemTotal"):
                memory = f"{int(line.split()[1]) / 2**20:.1f} GiB"
                break
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "unknown"
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none (CPU only)"
    return [
        ("CPU", cpu),
        ("Cores (logical / usable by this process)", f"{os.cpu_count()} / {usable}"),
        ("Load average at start (1, 5, 15 min)", load),
        ("RAM", memory),
        ("OS", platform.platform()),
        ("Python", platform.python_version()),
        ("torch / numpy / scipy", f"{torch.__version__} / {numpy.__version__} / {scipy.__version__}"),
        ("GPU", gpu),
    ]


def run_command(command: list[str], timeout: float) -> tuple[str, float, str | None]:
    """``(stdout, seconds, problem)`` of a command run from the repository root."""
    start = time.perf_counter()
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    try:
        done = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired as expired:
        out = expired.stdout.decode() if isinstance(expired.stdout, bytes) else (expired.stdout or "")
        return out, time.perf_counter() - start, f"stopped after the {timeout:.0f} s limit"
    problem = None
    if done.returncode != 0:
        tail = "\n".join(done.stderr.strip().splitlines()[-5:])
        problem = f"exit code {done.returncode}: {tail}"
    return done.stdout, time.perf_counter() - start, problem


def display(command: list[str]) -> str:
    """The command as a user would type it from the repository root."""
    shown = ["python" if c == sys.executable else c for c in command]
    shared = str(shared_folder().resolve())
    return " ".join(shlex.quote(c).replace(shared, "../shared") for c in shown)


def benchmark_section(bench: Benchmark) -> str:
    """A Markdown section with a benchmark's command and printed figures (or why there are none)."""
    path = REPO / bench.script
    heading = f"### {bench.title}\n\n"
    if not path.is_file():
        return heading + f"`{bench.script}` is not in this checkout; no figures.\n"
    command = [sys.executable, bench.script, *bench.args]
    out, seconds, problem = run_command(command, bench.timeout)
    text = heading + f"```\n{display(command)}\n```\n\nOutput ({seconds:.0f} s):\n\n```\n{out.strip() or '(nothing printed)'}\n```\n"
    if problem:
        text += f"\nThe script did not finish cleanly ({problem}).\n"
    return text


EVAL_NOTES = """\
The virtual cameras are the training sampler's, which issue 16 widened (focal lengths 0.45–1.3 in image
units, 2–9 m, floor-level to overhead, roll up to ±45°): these figures are not comparable with pages
generated before that change.  The refined method takes seconds per sample on this machine, so the page
is made with {clips} clips per setting and K = {views}.  Pages before 2026-12-19 used 2 clips: one sample per
setting and clip, so two samples: too few for figures a target is judged by.

Each clip gives one seeded sample per setting (a window of T frames at 30 fps, a random body,
K random virtual cameras) drawn exactly as training samples are (`flex2anim.data`); all methods
see the same samples.  "Exact 2D" = exact projections; "noisy 2D" = the training detector noise
(jitter, outliers, missed joints).  Metrics (17 Human3.6M joints unless said):

* **MPJPE**: root-relative (pelvis) joint error in each camera's frame, averaged over the views a
  method reconstructs (protocol #1); **PA-MPJPE**: after a per-frame similarity (Procrustes)
  alignment (protocol #2); **N-MPJPE**: after a per-frame least-squares scale.
* **Accel**: mean norm of the difference of second temporal differences (smoothness).
* **Bone err**: mean |length − true length| of the rigid bones among the 19 evaluation points;
  **L/R asym**: mean |left − right| of paired bones, from the joint positions.
* **Foot skate**: mean horizontal speed of the big toes in frames where the ground truth has the
  foot in contact (cm/frame at 30 fps; world positions through the true camera poses).
* **Contact F1**: predicted vs true foot contacts (FLEX only). **Cam rot err**: angle between the
  estimated and true relative rotations of all camera pairs (FLEX: from its per-view root rotations).
* **Missing**: joints a method could not reconstruct (DLT needs two views with the joint; a point
  behind a camera is rejected). **Speed**: frames per second of that method on this machine
  (FLEX: the network on one sample at a time; DLT + IK: triangulation and the fit).

Methods: **FLEX** (no cameras given) on all K views, and on view 0 alone; **FLEX + refinement**:
the network's answer refined against every view's 2D keypoints (`flex2anim.refine`, the default of
`flex2anim run`: cameras, focal lengths and body estimated together, no camera given, default focal
1.0 as the start; "Focal err" is its mean |estimated / true − 1|); **FLEX + refinement, height given**:
the same outputs scaled to the sample's true T-pose height, as `flex2anim run --body-height` does
(`flex2anim.evaluation.suite.with_true_height`): the virtual bodies are 1.45–2.0 m tall, drawn
independently of the cameras and framed alike, so no uncalibrated view tells their size, and the
refined row's MPJPE carries the network's guess of it (PA-MPJPE, camera rotations and focal lengths
are the same in both rows); **DLT** (confidence-
weighted linear triangulation) with the exact cameras (the calibrated upper bound), with cameras
perturbed by 3 % and 4 % (rotation off by N(0, σ) rad about a random axis, centre off by N(0, σ·d)
per axis, one draw per camera), and with cameras estimated from the 2D keypoints alone (essential
matrices, 8-point RANSAC + robust refinement, known intrinsics; scale from the default adult
skeleton, since nothing else fixes it); **DLT + IK**: the canonical skeleton fitted to the
exact-camera DLT points with `scipy.optimize.least_squares` (rotations per frame, one set of bone
lengths).  A "–" means not applicable.

Real recording: the methods on the Pose2Sim demo's real OpenPose detections, scored against
Pose2Sim's own triangulation (`pose-3d/*.trc`) on the 12 limb joints; **DLT, real calibration**
triangulates the same detections with the same calibration as that reference (near zero on the
static trial by construction; with fewer cameras than the reference used, the mean over every subset
of them, as for FLEX), and **DLT + IK, real calibration** fits the canonical skeleton (one
symmetric set of bone lengths, as every flex2anim answer has) to those points
(`flex2anim.evaluation.ik_baseline.fit_skeleton`): what constant bones cost against a reference whose
bones stretch from frame to frame (an indication, not a strict bound: the fit has its own
regularisation, and on the 12-frame static trial the refinement scores below it); **IK on the
reference** fits the same skeleton to the reference's limb joints themselves: one answer of that form,
so the best one comes at least that close. **Contact F1**: foot contacts (probability above 0.5; the
refinement's after its check against the views) against those of Pose2Sim's filtered triangulation
(`pose-3d/*_filt_butterworth.trc`): a foot is planted where its heel or big toe moves under 0.3 m/s
within 5 cm of the floor (`flex2anim.evaluation.pose2sim.reference_contacts`).
"""


def peer_section(results: Path) -> str:
    """The side-by-side with Pose2Sim from the results file of ``benchmarks/peer_pose2sim.py``
    (not rerun here: it builds Pose2Sim's own 2 GB environment and takes minutes)."""
    heading = "## Against Pose2Sim, the open peer\n\n"
    shown = results.relative_to(REPO) if results.is_relative_to(REPO) else results
    if not results.is_file():
        return heading + f"`{shown}` is not in this checkout: run `python benchmarks/peer_pose2sim.py`.\n"
    from peer_pose2sim import render_markdown

    intro = (
        "Pose2Sim 0.10.49 (in an environment of its own, with OpenSim 4.6) and flex2anim on the same inputs. "
        f"The figures are those of the last run of the command below, read from `{shown}` (this page does "
        "not rerun it); the protocol is in the docstring of `benchmarks/peer_pose2sim.py`.\n\n"
    )
    return heading + intro + render_markdown(json.loads(results.read_text()))


def other_benchmarks(mocap: Path, quick: bool, clips: int) -> list[Benchmark]:
    """The benchmark scripts of the page's "Other benchmarks", in order."""
    return [
        Benchmark("Training-data loader throughput", "benchmarks/loader_throughput.py",
                  ("--data", str(mocap / "reactidle"), "--batches", "3" if quick else "10"), 600),
        Benchmark("Training speed", "benchmarks/train_speed.py", ("--steps", "2" if quick else "8"), 900),
        Benchmark("Inference speed and memory", "benchmarks/inference_speed.py",
                  ("--skip-long",) if quick else ("--frames", "1000", "--long-frames", "100000", "--repeats", "2"), 1800),
        Benchmark("Foot skate and floor penetration before and after clean-up", "benchmarks/cleanup_figures.py",
                  ("--clips", "2" if quick else "8"), 900),
        Benchmark("Videos in", "benchmarks/video_detection.py", ("--skip-run",) if quick else (), 1800),
        Benchmark("The refinement started from the truth", "benchmarks/refine_from_truth.py",
                  ("--data", str(mocap / "bandai"), "--data", str(mocap / "reactidle"),
                   "--clips", "1" if quick else str(clips)), 900),
        Benchmark("The refinement against the network alone, over seeds", "benchmarks/refine_vs_network.py",
                  ("--data", str(mocap / "bandai"), "--data", str(mocap / "reactidle"),
                   "--clips", "1" if quick else str(clips), "--seeds", "0" if quick else "0,1,2"), 1800),
    ]


def replace_section(page: str, bench: Benchmark) -> str:
    """``page`` with the section of ``bench`` run again in its place, and named at the top."""
    heading = f"### {bench.title}\n"
    if heading not in page:
        raise SystemExit(f"{bench.title!r} is not a section of the page")
    start = page.index(heading)
    end = page.find("\n### ", start + len(heading))
    end = page.index("\nTotal time of this page") if end < 0 else end
    return noted_as_regenerated(page[:start] + benchmark_section(bench) + page[end:], bench.title)


def replace_peer_section(page: str, results: Path) -> str:
    """``page`` with its side-by-side with Pose2Sim rendered again from ``results`` (nothing is run),
    and named at the top."""
    heading, after = "## Against Pose2Sim, the open peer\n", "## Other benchmarks\n"
    if heading not in page or after not in page:
        raise SystemExit("the page has no side-by-side with Pose2Sim to replace")
    start, end = page.index(heading), page.index(after)
    return noted_as_regenerated(page[:start] + peer_section(results) + "\n" + page[end:], "Against Pose2Sim, the open peer")


def noted_as_regenerated(page: str, title: str) -> str:
    """``page`` with ``title`` in the line under its header that lists the sections regenerated alone."""
    note = "Regenerated alone since (`--only`, `--peer-only`): "
    lines = page.split("\n")
    at = next(i for i, line in enumerate(lines) if line.startswith("Generated by")) + 2
    if lines[at].startswith("Regenerated alone since"):
        if title not in lines[at]:
            lines[at] = lines[at].rstrip(".") + f"; {title}."
    else:
        lines[at:at] = [f"{note}{title}.", ""]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--clips", type=int, default=8, help="mocap clips of the evaluation")
    parser.add_argument("--quick", action="store_true", help="eval --quick and short benchmark runs (a smoke test)")
    parser.add_argument("--views", default="2,4", help="view counts of the evaluation (flex2anim eval --views)")
    parser.add_argument("--eval-dir", type=Path,
                        help="reuse eval.md of this folder, written by the evaluation command the page shows, instead of running it")
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "benchmarks.md")
    parser.add_argument("--peer-results", type=Path, default=REPO / "benchmarks" / "results" / "peer_pose2sim.json",
                        help="results file of benchmarks/peer_pose2sim.py")
    parser.add_argument("--only", action="append", metavar="TITLE",
                        help="run only this benchmark of 'Other benchmarks' again and replace its section of --out in place")
    parser.add_argument("--peer-only", action="store_true",
                        help="render only the side-by-side with Pose2Sim again from --peer-results, in place of --out's")
    args = parser.parse_args()

    if args.peer_only:
        if not args.out.is_file():
            raise SystemExit(f"{args.out}: no page to replace a section of (run without --peer-only first)")
        with atomic_write(args.out, "w") as handle:
            handle.write(replace_peer_section(args.out.read_text(), args.peer_results))
        print(f"wrote {args.out}")
        return
    mocap = shared_folder() / "data" / "mocap"
    if args.only:
        titles = {b.title: b for b in other_benchmarks(mocap, args.quick, args.clips)}
        if not args.out.is_file():
            raise SystemExit(f"{args.out}: no page to replace a section of (run without --only first)")
        page = args.out.read_text()
        for title in args.only:
            if title not in titles:
                raise SystemExit(f"no benchmark titled {title!r}; the titles: {', '.join(titles)}")
            page = replace_section(page, titles[title])
        with atomic_write(args.out, "w") as handle:
            handle.write(page)
        print(f"wrote {args.out}")
        return
    demo = shared_folder() / "data" / "pose2sim_demo"
    start = time.perf_counter()
    sections = ["# Benchmarks\n", "Generated by `python benchmarks/make_benchmarks_doc.py`; do not edit by hand.\n"]
    from flex2anim.evaluation.report import markdown_table

    sections.append("## Machine\n\n" + markdown_table(["Item", "Value"], machine_description()) + "\n")

    with tempfile.TemporaryDirectory() as tmp:
        command = [sys.executable, "-m", "flex2anim", "eval", "--data", str(mocap / "bandai"), "--data", str(mocap / "reactidle"),
                   "--seed", "0", "--out-dir", tmp, "--device", "cpu"]
        command += ["--quick"] if args.quick else ["--clips", str(args.clips)]
        if args.views:
            command += ["--views", args.views]
        if demo.is_dir():
            command += ["--pose2sim", str(demo)]
        if args.eval_dir is None:
            out, seconds, problem = run_command(command, timeout=3600)
            report = Path(tmp) / "eval.md"
            timing = f"({seconds:.0f} s.)"
        else:
            report, problem = args.eval_dir / "eval.md", "no eval.md in --eval-dir"
            timing = "(Run separately with this command; its report is reused here.)"
        text = f"## Accuracy against the alternatives\n\n```\n{display(command).replace(tmp, 'eval-out')}\n```\n\n"
        if report.is_file():
            body = report.read_text().split("\n", 2)[2]  # drop the report's own title
            notes = EVAL_NOTES.format(clips="2" if args.quick else args.clips, views="1, 2, 4" if args.quick and not args.views
                                      else ", ".join((args.views or "1,2,3,4,8").split(",")))
            text += f"{timing}\n\n{notes}\n{body}"
        else:
            text += f"The evaluation did not produce its report ({problem}).\n"
        sections.append(text.replace("## Real recording", "### Real recording"))

    sections.append(peer_section(args.peer_results))

    benchmarks = other_benchmarks(mocap, args.quick, args.clips)
    sections.append("## Other benchmarks\n")
    sections += [benchmark_section(b) for b in benchmarks]
    sections.append(f"\nTotal time of this page: {time.perf_counter() - start:.0f} s.\n")
    with atomic_write(args.out, "w") as handle:
        handle.write("\n".join(sections))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
