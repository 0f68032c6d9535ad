"""Real clients import what flex2anim writes (issue 6): Blender, three.js, the Khronos glTF Validator.

Every kind of file the project writes (BVH in metres and centimetres, per-camera BVH files,
GLB and glTF+bin with and without per-camera animations and cameras), from a hand-made walking
clip with moving cameras and from the shipped example run through ``flex2anim run``, is opened
by the real programs as subprocesses: Blender 5.0.1 (PyPI ``bpy`` in its own Python 3.11
environment, ``tests/clients/blender_import.py``), three.js (``BVHLoader``/``GLTFLoader`` under
Node, ``tests/clients/three_sample.mjs``) and the glTF Validator
(``tests/clients/validate_gltf.mjs``).  The joint positions they show are compared with the
project's own forward kinematics within 1 mm.

Where the clients are (installed by ``.ci/install-clients``):

* Blender's Python: ``$FLEX2ANIM_BLENDER_PYTHON``, else
  ``${FLEX2ANIM_CLIENTS:-~/.cache/flex2anim-clients}/blender-5.0.1/bin/python``;
* Node: ``node`` on ``PATH``; three.js and gltf-validator: ``tests/clients/node_modules``.

A missing client skips these tests, except under ``CI=true``, where it fails them.

Axes: flex2anim's world is Y up, the character faces +Z, its left is +X.  Blender is Z up; both
of its importers (BVH with the default ``axis_forward='-Z', axis_up='Y'``, and glTF) map a Y-up
point ``(x, y, z)`` to ``(x, -z, y)``, so the character faces Blender's -Y (towards the viewer
of Blender's Front view).  three.js is Y up like the files.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pytest
from _synthetic_motion import walking_motion

from flex2anim.kinematics import rest_height
from flex2anim.motion import Motion, camera_poses
from flex2anim.skeleton import JOINT_NAMES, POINT_NAMES

CLIENTS = Path(__file__).parent / "clients"

pytestmark = pytest.mark.clients

BPY_VERSION = "5.0.1"
REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "pose2sim_balancing.json"
SHIPPED_MODEL = REPO / "flex2anim" / "models" / "flex_default.pt"
#: Largest allowed distance between a client's joint and ours, metres.
TOLERANCE_M = 1e-3
#: Largest height of the lowest point of a clip's first frame above or below the floor, metres.
FLOOR_TOLERANCE_M = 0.01
#: Blender's frame rate for a new scene (factory settings).
BLENDER_DEFAULT_FPS = 24.0
#: glTF camera axes in the OpenCV camera frame: +Y up = -y_cv, looking down -Z = +z_cv.
CV_TO_GL = np.diag([1.0, -1.0, -1.0])


def client_missing(what: str) -> None:
    """Skip, or fail under ``CI=true``, because a client program is not installed."""
    message = f"{what} is not installed (run .ci/install-clients)"
    if os.environ.get("CI") == "true":
        pytest.fail(message)
    pytest.skip(message)


def blender_python() -> Path:
    """The Python interpreter of the Blender (bpy) virtual environment."""
    configured = os.environ.get("FLEX2ANIM_BLENDER_PYTHON")
    if configured:
        python = Path(configured)
    else:
        root = Path(os.environ.get("FLEX2ANIM_CLIENTS", Path.home() / ".cache" / "flex2anim-clients"))
        python = root / f"blender-{BPY_VERSION}" / "bin" / "python"
    if not python.is_file():
        client_missing(f"Blender {BPY_VERSION} (bpy) at {python}")
    return python


def node_program() -> str:
    """``node``, with three.js and gltf-validator installed under ``tests/clients/node_modules``."""
    node = shutil.which("node")
    if node is None:
        client_missing("node")
    for package in ("three", "gltf-validator"):
        if not (CLIENTS / "node_modules" / package / "package.json").is_file():
            client_missing(f"npm package {package} in {CLIENTS / 'node_modules'}")
    return node


def run_client(command: list[str], output: Path) -> dict:
    """Run a client script that writes ``output`` (JSON) and return what it wrote."""
    result = subprocess.run(command, capture_output=True, text=True, timeout=120,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    if result.returncode != 0:
        pytest.fail(f"{' '.join(map(str, command))} failed:\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}")
    return json.loads(output.read_text())


def blender_batch(jobs: dict[str, dict], folder: Path) -> dict[str, dict]:
    """Run Blender imports in one Blender session (``tests/clients/blender_import.py --batch``).

    Args:
        jobs: key -> ``{"input", "frames", "options", "scene_fps", "all_actions"}`` (see the script).
        folder: where the job list and the reports go (one batch per folder).

    Returns:
        key -> the script's report for that import, or ``{"error": traceback}``.
    """
    listed = [{**job, "input": str(job["input"]), "output": str(folder / f"blender-{i}.json")}
              for i, job in enumerate(jobs.values())]
    jobs_path = folder / "blender-jobs.json"
    jobs_path.write_text(json.dumps(listed))
    command = [str(blender_python()), str(CLIENTS / "blender_import.py"), "--batch", str(jobs_path)]
    result = subprocess.run(command, capture_output=True, text=True, timeout=600, env={**os.environ, "OMP_NUM_THREADS": "1"})
    if result.returncode != 0:
        pytest.fail(f"{' '.join(command)} failed:\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}")
    return {key: json.loads(Path(job["output"]).read_text()) for key, job in zip(jobs, listed)}


def blender_report(reports: dict[str, dict], key: str) -> dict:
    """One import's report; fails the test with Blender's traceback if that import failed."""
    report = reports[key]
    if "error" in report:
        pytest.fail(f"Blender could not import {key}:\n{report['error']}")
    return report


def three_sample(path: Path, times: list[float]) -> dict:
    """Load ``path`` with three.js and sample every clip at ``times`` seconds."""
    output = path.with_name(path.name + ".three.json")
    return run_client([node_program(), str(CLIENTS / "three_sample.mjs"), str(path), str(output), *map(str, times)], output)


def validate(path: Path) -> dict:
    """The Khronos glTF Validator's report on ``path``."""
    output = path.with_name(path.name + ".validator.json")
    return run_client([node_program(), str(CLIENTS / "validate_gltf.mjs"), str(path), str(output)], output)


def y_up_to_blender(points: np.ndarray) -> np.ndarray:
    """``(..., 3)`` Y-up points (x, y, z) as Blender's importers place them: ``(x, -z, y)``, Z up."""
    return np.stack([points[..., 0], -points[..., 2], points[..., 1]], axis=-1)


def view_points(points: np.ndarray, world_from_cam: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """``(T, P, 3)`` world points in one camera's Y-up frame (x right, y up, looking down -Z).

    ``world_from_cam (T, 3, 3)`` and ``centres (T, 3)`` are the camera's OpenCV pose.
    """
    return np.einsum("ij,tkj,tpk->tpi", CV_TO_GL, world_from_cam, points - centres[:, None])


@dataclass
class Clip:
    """What one written file should show.

    Attributes:
        path: the file.
        points: ``(T, P, 3)`` world positions (metres, Y up) of ``POINT_NAMES`` (the clip or world animation).
        fps: frames per second.
        scale: metres per file unit (BVH in centimetres: 0.01).
        views: per-camera animation name -> ``(T, P, 3)`` points in that camera's Y-up frame.
        cameras: camera name -> ``(world-from-camera (T, 3, 3), centres (T, 3))`` OpenCV poses, world.
        rest_height: height of the skeleton's T-pose, metres.
        in_world: the clip is in the world frame, feet on the floor (not in a camera's frame).
    """

    path: Path
    points: np.ndarray
    fps: float
    rest_height: float
    scale: float = 1.0
    views: dict[str, np.ndarray] = field(default_factory=dict)
    cameras: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    in_world: bool = True

    @property
    def num_frames(self) -> int:
        return int(self.points.shape[0])

    def sample_frames(self) -> list[int]:
        """Motion frames (0-based) the clients are compared at: first, last and three in between."""
        last = self.num_frames - 1
        return sorted({0, 1, last // 3, (2 * last) // 3, last})


def motion_cameras(motion: Motion) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Camera name -> OpenCV world pose track implied by ``motion``'s per-camera roots."""
    if motion.cameras is None:
        return {}
    rotations, centres = camera_poses(motion)
    return {name: (rotations[k], centres[k]) for k, name in enumerate(motion.cameras.names)}


def motion_views(motion: Motion) -> dict[str, np.ndarray]:
    """Per-camera animation name -> the motion's points in that camera's Y-up frame."""
    points = motion.world_points()
    return {name: view_points(points, *pose) for name, pose in motion_cameras(motion).items()}


@pytest.fixture(scope="module")
def synthetic_motion() -> Motion:
    """The hand-made walking clip with two moving cameras."""
    return walking_motion()


@pytest.fixture(scope="module")
def synthetic_bvh(synthetic_motion: Motion, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Clip]:
    """Every kind of BVH: metres, centimetres, and one per camera (as ``flex2anim run --per-camera``)."""
    from exporters.bvh import write_bvh
    from flex2anim.motion import camera_view_motion

    folder = tmp_path_factory.mktemp("synthetic_bvh")
    motion = synthetic_motion
    points, cameras, height = motion.world_points(), motion_cameras(motion), rest_height(motion.skeleton)
    clips: dict[str, Clip] = {}
    for units, scale in (("m", 1.0), ("cm", 0.01)):
        path = folder / f"walk_{units}.bvh"
        write_bvh(motion, path, units=units)
        clips[path.name] = Clip(path, points, motion.fps, height, scale)
    for k, name in enumerate(motion.cameras.names):
        path = folder / f"walk.{name}.bvh"
        write_bvh(camera_view_motion(motion, k), path, units="cm")
        clips[path.name] = Clip(path, view_points(points, *cameras[name]), motion.fps, height, 0.01, in_world=False)
    return clips


@pytest.fixture(scope="module")
def synthetic_gltf(synthetic_motion: Motion, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Clip]:
    """Every kind of glTF: .glb and .gltf+.bin, with and without per-camera animations and cameras."""
    from exporters.gltf import write_gltf

    folder = tmp_path_factory.mktemp("synthetic_gltf")
    motion = synthetic_motion
    still = replace(motion, cameras=None)
    points, height = motion.world_points(), rest_height(motion.skeleton)
    clips: dict[str, Clip] = {}
    for name, source, per_camera in (("walk.glb", motion, False), ("walk_per_camera.glb", motion, True),
                                     ("walk_per_camera.gltf", motion, True), ("walk_no_cameras.glb", still, False),
                                     ("walk_no_cameras.gltf", still, False)):
        path = folder / name
        write_gltf(source, path, per_camera=per_camera)
        clips[name] = Clip(path, points, motion.fps, height, views=motion_views(source) if per_camera else {},
                           cameras=motion_cameras(source))
    return clips


@pytest.fixture(scope="module")
def example_clips(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Clip]:
    """The shipped example through ``flex2anim run`` with the shipped model: BVH (cm, the default),
    GLB and glTF, then with ``--per-camera`` (GLB/glTF with per-camera animations, one BVH per view).

    What the files should show comes from the motion of the same run written as ``.npz``.
    """
    from exporters.npz import read_motion_npz
    from flex2anim.commands.run import per_camera_bvh_path

    for needed in (EXAMPLE, SHIPPED_MODEL):
        if not needed.is_file():
            if os.environ.get("CI") == "true":
                pytest.fail(f"{needed.relative_to(REPO)} is missing")
            pytest.skip(f"{needed.relative_to(REPO)} is missing")
    folder = tmp_path_factory.mktemp("example")
    for stem, extra in (("example", []), ("example_per_camera", ["--per-camera"])):
        outputs = [arg for suffix in ("bvh", "glb", "gltf", "npz") for arg in ("-o", str(folder / f"{stem}.{suffix}"))]
        result = subprocess.run([sys.executable, "-m", "flex2anim", "run", str(EXAMPLE), "--device", "cpu", *outputs, *extra],
                                capture_output=True, text=True, timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"})
        assert result.returncode == 0, result.stderr[-3000:]
    motion = read_motion_npz(folder / "example.npz").motion
    assert motion.cameras is not None, "the example's motion has no camera tracks"
    points, cameras, views = motion.world_points(), motion_cameras(motion), motion_views(motion)
    height = rest_height(motion.skeleton)
    clips = {name: Clip(folder / name, points, motion.fps, height, 1.0, cameras=cameras)
             for name in ("example.bvh", "example.glb", "example.gltf")}
    for name in ("example_per_camera.glb", "example_per_camera.gltf"):
        clips[name] = Clip(folder / name, points, motion.fps, height, views=views, cameras=cameras)
    for view in motion.cameras.names:
        path = per_camera_bvh_path(folder / "example_per_camera.bvh", view)
        clips[path.name] = Clip(path, views[view], motion.fps, height, 1.0, in_world=False)
    return clips


#: Test parameters: the file names written by the fixtures; "example_per_camera.*.bvh" are all
#: per-camera BVH files of the example.
SYNTHETIC_BVH = ("walk_m.bvh", "walk_cm.bvh", "walk.cam0.bvh", "walk.cam1.bvh")
SYNTHETIC_GLTF = ("walk.glb", "walk_per_camera.glb", "walk_per_camera.gltf", "walk_no_cameras.glb", "walk_no_cameras.gltf")
EXAMPLE_BVH = ("example.bvh", "example_per_camera.*.bvh")
EXAMPLE_GLTF = ("example.glb", "example.gltf", "example_per_camera.glb", "example_per_camera.gltf")


def clips_named(clips: dict[str, Clip], pattern: str) -> list[Clip]:
    """The written files matching one test parameter (a glob pattern)."""
    found = [clip for name, clip in clips.items() if Path(name).match(pattern)]
    assert found, f"no written file matches {pattern}"
    return found


@pytest.fixture(params=SYNTHETIC_BVH + EXAMPLE_BVH)
def bvh_clips(request: pytest.FixtureRequest) -> list[Clip]:
    source = "example_clips" if request.param.startswith("example") else "synthetic_bvh"
    return clips_named(request.getfixturevalue(source), request.param)


@pytest.fixture(params=SYNTHETIC_GLTF + EXAMPLE_GLTF)
def gltf_clip(request: pytest.FixtureRequest) -> Clip:
    source = "example_clips" if request.param.startswith("example") else "synthetic_gltf"
    (clip,) = clips_named(request.getfixturevalue(source), request.param)
    return clip


def assert_points_close(names: list[str], found: np.ndarray, expected: np.ndarray, what: str) -> None:
    """Client points ``(F, N, 3)`` of bones ``names`` against ours ``(F, P, 3)`` in POINT_NAMES order."""
    missing = [n for n in JOINT_NAMES if n not in names]
    assert not missing, f"{what}: joints {missing} are missing from {names}"
    keep = [i for i, n in enumerate(names) if n in POINT_NAMES]
    error = np.linalg.norm(found[:, keep] - expected[:, [POINT_NAMES.index(names[i]) for i in keep]], axis=-1)
    worst = np.unravel_index(np.argmax(error), error.shape)
    assert error.max() < TOLERANCE_M, (
        f"{what}: {names[keep[worst[1]]]} at sample {worst[0]} is {1000 * error.max():.2f} mm off")


# ------------------------------------------------------------------------------------------- the harness


HAND_BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 0.5 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 0.25 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.5
0 1 0 0 0 0 0 0 0
0 1 1 90 0 0 0 0 0
"""


@pytest.fixture(scope="module")
def hand_bvh(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A two-joint BVH whose world positions are known by hand: the Spine is 0.5 m above the Hips;
    in the second frame the Hips move 1 m along +Z and turn 90 degrees about +Z (Spine to -X)."""
    path = tmp_path_factory.mktemp("hand") / "hand.bvh"
    path.write_text(HAND_BVH)
    return path


HAND_POINTS = np.array([[[0.0, 1.0, 0.0], [0.0, 1.5, 0.0]], [[0.0, 1.0, 1.0], [-0.5, 1.0, 1.0]]])


def default_blender_jobs(clips: dict[str, Clip]) -> dict[str, dict]:
    """One default import of every clip, sampled at its :meth:`Clip.sample_frames`.

    BVH: motion frame k at Blender frame 1 + k.  glTF, into the 24 fps scene: at frame k * 24 / fps,
    with every action (the per-camera animations) sampled.
    """
    jobs = {}
    for name, clip in clips.items():
        if clip.path.suffix == ".bvh":
            jobs[name] = {"input": clip.path, "frames": [1 + k for k in clip.sample_frames()]}
        else:
            frames = [k * BLENDER_DEFAULT_FPS / clip.fps for k in clip.sample_frames()]
            jobs[name] = {"input": clip.path, "frames": frames, "all_actions": True}
    return jobs


@pytest.fixture(scope="module")
def blender_synthetic(hand_bvh: Path, synthetic_bvh: dict[str, Clip], synthetic_gltf: dict[str, Clip]) -> dict[str, dict]:
    """Blender's reports on the hand-written BVH and every synthetic file, from one Blender session:
    default imports (:func:`default_blender_jobs`) and the settings docs/clients.md describes."""
    clips = {**synthetic_bvh, **synthetic_gltf}
    jobs = default_blender_jobs(clips)
    jobs["hand.bvh"] = {"input": hand_bvh, "frames": [1, 2]}
    cm, m, glb = clips["walk_cm.bvh"], clips["walk_m.bvh"], clips["walk.glb"]
    jobs["walk_cm.bvh recommended"] = {"input": cm.path, "frames": [1 + k for k in cm.sample_frames()],
                                       "options": {"update_scene_fps": True, "global_scale": 0.01}}
    jobs["walk_m.bvh use_fps_scale"] = {"input": m.path, "options": {"use_fps_scale": True},
                                        "frames": [1 + k * BLENDER_DEFAULT_FPS / m.fps for k in m.sample_frames()]}
    jobs["walk.glb scene at clip fps"] = {"input": glb.path, "frames": glb.sample_frames(), "scene_fps": glb.fps}
    return blender_batch(jobs, hand_bvh.parent)


@pytest.fixture(scope="module")
def blender_example(example_clips: dict[str, Clip]) -> dict[str, dict]:
    """Blender's reports on the shipped example's files (default imports), from one Blender session."""
    return blender_batch(default_blender_jobs(example_clips), next(iter(example_clips.values())).path.parent)


def blender_reports(request: pytest.FixtureRequest, clip: Clip) -> dict[str, dict]:
    """The Blender reports of the batch that holds ``clip``."""
    return request.getfixturevalue("blender_example" if clip.path.name.startswith("example") else "blender_synthetic")


def test_blender_harness_on_hand_written_bvh(blender_synthetic: dict[str, dict]) -> None:
    report = blender_report(blender_synthetic, "hand.bvh")
    assert report["blender"] == BPY_VERSION
    (armature,) = report["armatures"]
    heads = np.array(armature["heads"][armature["action"]])
    np.testing.assert_allclose(heads, y_up_to_blender(HAND_POINTS), atol=1e-6)
    np.testing.assert_allclose(heads[0], [[0.0, 0.0, 1.0], [0.0, 0.0, 1.5]], atol=1e-6)


def test_three_harness_on_hand_written_bvh(hand_bvh: Path) -> None:
    report = three_sample(hand_bvh, [0.0, 0.5])
    (clip,) = report["clips"]
    assert report["bones"] == ["Hips", "Spine"]
    np.testing.assert_allclose(report["samples"][clip["name"]], HAND_POINTS, atol=1e-6)


# ------------------------------------------------------------------------------------------- validator


def test_gltf_validator_reports_no_errors_or_warnings(gltf_clip: Clip) -> None:
    report = validate(gltf_clip.path)
    issues = report["issues"]
    listed = [(m["code"], m["severity"], m.get("pointer")) for m in issues["messages"]]
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, listed
    assert not issues["truncated"]
    assert report["info"]["animationCount"] == 1 + len(gltf_clip.views)


# ----------------------------------------------------------------------------------------------- Blender


def blender_heads(report: dict, action: str | None = None) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Bone names, ``(F, N, 3)`` heads and tails of the one armature for ``action`` (default: as imported)."""
    (armature,) = report["armatures"]
    key = armature["action"] if action is None else action
    return armature["bones"], np.array(armature["heads"][key]), np.array(armature["tails"][key])


def assert_stands_like_a_person(report: dict, clip: Clip, with_tails: bool, scale: float = 1.0) -> None:
    """What a user sees in Blender (metres after ``scale``, Z up) at the first sampled frame: the head
    above the hips and the lowest point on the floor; and a rest pose (T-pose) as tall as the clip's
    skeleton, of human size.  Points are the bone heads, and with ``with_tails`` the bone tails too
    (a BVH leaf bone's tail is its End Site)."""
    what = f"Blender {clip.path.name}"
    (armature,) = report["armatures"]
    names, heads, tails = blender_heads(report)
    points = np.concatenate([heads[0], tails[0]] if with_tails else [heads[0]]) * scale
    rest = np.array(armature["rest_heads"] + (armature["rest_tails"] if with_tails else [])) * scale
    hips, head = heads[0, names.index("Hips")] * scale, heads[0, names.index("Head")] * scale
    assert head[2] - hips[2] > 0.4, f"{what}: the head is not above the hips ({head}, {hips})"
    lowest = points[:, 2].min()
    assert abs(lowest) < FLOOR_TOLERANCE_M, f"{what}: the lowest point is at z = {lowest:.3f} m, not on the floor"
    height = rest[:, 2].max() - rest[:, 2].min()
    assert abs(height - clip.rest_height) < TOLERANCE_M, f"{what}: T-pose {height:.4f} m tall, the skeleton {clip.rest_height:.4f} m"
    assert 1.4 < height < 2.1, f"{what}: T-pose {height:.2f} m tall, not human size"


def test_blender_bvh_default_import(bvh_clips: list[Clip], request: pytest.FixtureRequest) -> None:
    """Default BVH import: motion frame k at Blender frame 1 + k, the scene's fps left at 24."""
    for clip in bvh_clips:
        frames = clip.sample_frames()
        report = blender_report(blender_reports(request, clip), clip.path.name)
        names, heads, _ = blender_heads(report)
        assert report["fps"] == BLENDER_DEFAULT_FPS
        assert report["actions"][0]["frame_range"] == [1.0, float(clip.num_frames)]
        assert_points_close(names, heads * clip.scale, y_up_to_blender(clip.points[frames]), f"Blender {clip.path.name}")
        if clip.in_world:
            assert_stands_like_a_person(report, clip, with_tails=True, scale=clip.scale)


def test_blender_bvh_recommended_import(synthetic_bvh: dict[str, Clip], blender_synthetic: dict[str, dict]) -> None:
    """The documented settings: scene fps from the file, 1 Blender unit = 1 m for a centimetre file."""
    clip = synthetic_bvh["walk_cm.bvh"]
    frames = clip.sample_frames()
    report = blender_report(blender_synthetic, "walk_cm.bvh recommended")
    names, heads, _ = blender_heads(report)
    assert report["fps"] == pytest.approx(clip.fps)
    assert_points_close(names, heads, y_up_to_blender(clip.points[frames]), "Blender walk_cm.bvh (recommended)")
    assert_stands_like_a_person(report, clip, with_tails=True)
    forward = np.cross(heads[0, names.index("LeftUpLeg")] - heads[0, names.index("RightUpLeg")], [0.0, 0.0, 1.0])
    assert forward @ [0.0, -1.0, 0.0] > 0.95 * np.linalg.norm(forward), f"faces {forward}, not Blender's -Y"
    walked = heads[-1, names.index("Hips")] - heads[0, names.index("Hips")]
    assert walked[1] < -0.9 * np.linalg.norm(walked), f"walks along {walked}, not Blender's -Y"


def test_blender_bvh_fps_scale(synthetic_bvh: dict[str, Clip], blender_synthetic: dict[str, dict]) -> None:
    """``use_fps_scale``: the clip is retimed to the 24 fps scene (frame k at 1 + k * 24 / fps)."""
    clip = synthetic_bvh["walk_m.bvh"]
    frames = clip.sample_frames()
    report = blender_report(blender_synthetic, "walk_m.bvh use_fps_scale")
    names, heads, _ = blender_heads(report)
    assert report["fps"] == BLENDER_DEFAULT_FPS
    assert_points_close(names, heads, y_up_to_blender(clip.points[frames]), "Blender walk_m.bvh (use_fps_scale)")


def assert_blender_cameras(report: dict, clip: Clip, frames: list[int]) -> None:
    """Blender's camera objects sit and look where the clip's cameras do."""
    found = {camera["name"]: camera for camera in report["cameras"]}
    assert sorted(found) == sorted(clip.cameras), f"cameras {sorted(found)}, expected {sorted(clip.cameras)}"
    for name, (world_from_cam, centres) in clip.cameras.items():
        camera = found[name]
        for key, expected in (("positions", centres), ("forward", world_from_cam[..., 2]), ("up", -world_from_cam[..., 1])):
            error = np.abs(np.array(camera[key]) - y_up_to_blender(expected[frames])).max()
            assert error < TOLERANCE_M, f"Blender camera {name} {key} off by {error:.4f}"


def test_blender_gltf_default_import(gltf_clip: Clip, request: pytest.FixtureRequest) -> None:
    """Default glTF import into a 24 fps scene: time t at Blender frame 24 t, from frame 0."""
    frames = gltf_clip.sample_frames()
    report = blender_report(blender_reports(request, gltf_clip), gltf_clip.path.name)
    names, heads, _ = blender_heads(report)
    assert report["armatures"][0]["action"] == "world"
    assert_points_close(names, heads, y_up_to_blender(gltf_clip.points[frames]), f"Blender {gltf_clip.path.name}")
    assert_stands_like_a_person(report, gltf_clip, with_tails=False)
    assert sorted(a["name"] for a in report["actions"]) == sorted(["world", *gltf_clip.views])
    for view, points in gltf_clip.views.items():
        names, heads, _ = blender_heads(report, view)
        assert_points_close(names, heads, y_up_to_blender(points[frames]), f"Blender {gltf_clip.path.name} {view}")
    assert_blender_cameras(report, gltf_clip, frames)


def test_blender_gltf_scene_at_clip_fps(synthetic_gltf: dict[str, Clip], blender_synthetic: dict[str, dict]) -> None:
    """The documented setting: scene fps = clip fps before importing puts motion frame k on frame k."""
    clip = synthetic_gltf["walk.glb"]
    frames = clip.sample_frames()
    report = blender_report(blender_synthetic, "walk.glb scene at clip fps")
    names, heads, _ = blender_heads(report)
    assert report["fps"] == pytest.approx(clip.fps)
    assert report["actions"][0]["frame_range"] == [0.0, float(clip.num_frames - 1)]
    assert_points_close(names, heads, y_up_to_blender(clip.points[frames]), "Blender walk.glb at the clip's fps")


# ---------------------------------------------------------------------------------------------- three.js


def test_three_bvh_loader(bvh_clips: list[Clip]) -> None:
    for clip in bvh_clips:
        frames = clip.sample_frames()
        report = three_sample(clip.path, [k / clip.fps for k in frames])
        (animation,) = report["clips"]
        assert animation["duration"] == pytest.approx((clip.num_frames - 1) / clip.fps, abs=1e-4)
        found = np.array(report["samples"][animation["name"]]) * clip.scale
        assert_points_close(report["bones"], found, clip.points[frames], f"three.js {clip.path.name}")


def test_three_gltf_loader(gltf_clip: Clip) -> None:
    frames = gltf_clip.sample_frames()
    report = three_sample(gltf_clip.path, [k / gltf_clip.fps for k in frames])
    clips = {clip["name"]: clip for clip in report["clips"]}
    assert sorted(clips) == sorted(["world", *gltf_clip.views])
    assert clips["world"]["duration"] == pytest.approx((gltf_clip.num_frames - 1) / gltf_clip.fps, abs=1e-4)
    world = np.array(report["samples"]["world"])
    assert_points_close(report["bones"], world, gltf_clip.points[frames], f"three.js {gltf_clip.path.name}")
    for view, points in gltf_clip.views.items():
        found = np.array(report["samples"][view])
        assert_points_close(report["bones"], found, points[frames], f"three.js {gltf_clip.path.name} {view}")
    cameras = {camera["name"]: camera for camera in report["cameras"]}
    assert sorted(cameras) == sorted(gltf_clip.cameras)
    for name, camera in cameras.items():
        position = np.array(camera["positions"]["world"])
        forward, up = np.array(camera["forward"]["world"]), np.array(camera["up"]["world"])
        world_from_cam, centres = gltf_clip.cameras[name]
        assert np.abs(position - centres[frames]).max() < TOLERANCE_M, f"three.js camera {name} position"
        assert np.abs(forward - world_from_cam[frames][..., 2]).max() < TOLERANCE_M, f"three.js camera {name} forward"
        assert np.abs(up + world_from_cam[frames][..., 1]).max() < TOLERANCE_M, f"three.js camera {name} up"
        if name in gltf_clip.views:
            # The per-camera animation, seen through that camera, lands on the world animation.
            camera_axes = np.stack([np.cross(up, -forward), up, -forward], axis=-1)
            seen = np.einsum("tij,tpj->tpi", camera_axes, np.array(report["samples"][name])) + position[:, None]
            world_points = world[:, [report["bones"].index(n) for n in POINT_NAMES]]
            assert_points_close(report["bones"], seen, world_points, f"three.js {gltf_clip.path.name} {name} through its camera")
