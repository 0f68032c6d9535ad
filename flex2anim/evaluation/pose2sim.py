"""Real-recording check on the Pose2Sim demo: the model on real OpenPose detections against
Pose2Sim's own triangulation (``pose-3d/*.trc``, pseudo ground truth), on the limb joints.

* PA-MPJPE needs no calibration (per-frame similarity alignment).
* MPJPE is measured in each camera's frame: the calibration (``Calib_qualisys.toml``: Rodrigues
  rotation and translation in metres, world-to-camera, OpenCV axes) is used **only** to express
  the reference in the camera frames.  Both are made relative to the hip midpoint first (the
  reference has no pelvis marker), and the model's camera-frame prediction is used as it is.
* A sanity check: DLT triangulation of the same detections with the real calibration (lens
  distortion, below 0.3 % here, is ignored) against the TRC; and the canonical skeleton
  (symmetric, constant bone lengths, the form of every flex2anim answer) fitted to those points
  (:func:`flex2anim.evaluation.ik_baseline.fit_skeleton`): what constant bones cost against a
  reference, a free triangulation, whose bones stretch from frame to frame (an indication, not a
  strict bound: the fit has its own regularisation); and the same skeleton fitted to the reference's
  limb joints themselves ("IK on the reference"): one answer of that form, so the best one is at
  least that close.
* Foot contacts (contact F1, :func:`flex2anim.evaluation.metrics.contact_f1`) against those of
  Pose2Sim's filtered triangulation (:func:`reference_contacts`).

Pose2Sim writes TRC files Y up; its calibration world is Z up.  :data:`CALIBRATION_FROM_TRC`
maps the first onto the second (found by reprojecting the TRC markers into the detections;
the test suite checks that the reprojection error stays small).
"""

from __future__ import annotations

import itertools
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from flex2anim.cleanup import foot_speeds
from flex2anim.errors import InputError
from flex2anim.evaluation import metrics
from flex2anim.evaluation.ik_baseline import fit_skeleton
from flex2anim.evaluation.report import markdown_table
from flex2anim.triangulation import triangulate
from flex2anim.skeleton import INPUT_JOINT_NAMES

if TYPE_CHECKING:
    from flex2anim.refine import RefineOptions, Refinement

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

#: Calibration-world coordinates of a TRC point: ``X_calib = CALIBRATION_FROM_TRC @ X_trc``.
CALIBRATION_FROM_TRC = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
#: The limb joints compared: (TRC marker, model input joint).
LIMB_JOINTS: tuple[tuple[str, str], ...] = (
    ("LHip", "left_hip"), ("RHip", "right_hip"), ("LKnee", "left_knee"), ("RKnee", "right_knee"),
    ("LAnkle", "left_ankle"), ("RAnkle", "right_ankle"), ("LShoulder", "left_shoulder"),
    ("RShoulder", "right_shoulder"), ("LElbow", "left_elbow"), ("RElbow", "right_elbow"),
    ("LWrist", "left_wrist"), ("RWrist", "right_wrist"),
)
#: Indices of the limb joints in ``skeleton.INPUT_JOINT_NAMES`` (all among its first 17, the Human3.6M joints).
LIMB_INPUT = [INPUT_JOINT_NAMES.index(j) for _, j in LIMB_JOINTS]
_HIPS = (0, 1)  # indices of the hips in LIMB_JOINTS
#: The TRC markers of each foot (left, right) that tell whether it is planted.
FOOT_MARKERS: tuple[tuple[str, str], tuple[str, str]] = (("LHeel", "LBigToe"), ("RHeel", "RBigToe"))
#: A foot is planted where one of its markers moves slower than this (m/s) ...
PLANTED_SPEED = 0.3
#: ... within this height (m) of the floor (the trial's 5th percentile of the foot markers' heights).
PLANTED_HEIGHT = 0.05


def shared_folder() -> Path:
    """``$FLEX2ANIM_SHARED``, or ``<repo>/../shared``."""
    default = Path(__file__).resolve().parents[2].parent / "shared"
    return Path(os.environ.get("FLEX2ANIM_SHARED") or default)


def demo_folder() -> Path:
    """The Pose2Sim demo session in the shared data."""
    return shared_folder() / "data" / "pose2sim_demo"


@dataclass(frozen=True)
class TrcMarkers:
    """Marker trajectories of a TRC file.

    Attributes:
        names: ``M`` marker names.
        positions: ``(T, M, 3)`` positions in metres (NaN where missing).
        rate: frames per second (``DataRate``).
        frames: ``(T,)`` the ``Frame#`` column as written (Pose2Sim 0.10 writes the 0-based
            detection frame; the older files of the demo count from 1).
    """

    names: tuple[str, ...]
    positions: np.ndarray
    rate: float
    frames: np.ndarray


def read_trc(path: str | Path) -> TrcMarkers:
    """Read a TRC marker file (tab separated; header of 5 lines; positions in metres or mm)."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as error:
        raise InputError(f"cannot read TRC file ({error.strerror})", path) from error
    if len(lines) < 6 or not lines[0].startswith("PathFileType"):
        raise InputError("not a TRC file (no PathFileType header)", path)
    keys, values = lines[1].split("\t"), lines[2].split("\t")
    header = dict(zip((k.strip() for k in keys), (v.strip() for v in values)))
    try:
        count = int(header["NumMarkers"])
        rate = float(header["DataRate"])
    except (KeyError, ValueError) as error:
        raise InputError("TRC header lacks NumMarkers/DataRate", path) from error
    names = tuple(n.strip() for n in lines[3].split("\t")[2:] if n.strip())[:count]
    rows, frames = [], []
    for number, line in enumerate(lines[5:], start=6):
        if not line.strip():
            continue
        cells = line.split("\t")
        values = cells[2 : 2 + 3 * count]
        try:
            frames.append(int(float(cells[0])))
            rows.append([float(c) if c.strip() else np.nan for c in values] + [np.nan] * (3 * count - len(values)))
        except ValueError as error:
            raise InputError(f"line {number}: not a number", path) from error
    scale = {"m": 1.0, "mm": 0.001, "cm": 0.01}.get(header.get("Units", "m"), 1.0)
    positions = np.asarray(rows, dtype=np.float64).reshape(-1, count, 3) * scale
    return TrcMarkers(names, positions, rate, np.asarray(frames, dtype=np.int64))


@dataclass(frozen=True)
class Calibration:
    """Pinhole cameras of a Pose2Sim/OpenCV calibration file (world-to-camera).

    Attributes:
        names: ``K`` camera names.
        matrices: ``(K, 3, 3)`` intrinsic matrices, pixels.
        cam_from_world: ``(K, 3, 3)`` rotations (from the Rodrigues vectors).
        translations: ``(K, 3)`` translations, metres: ``x_cam = R X + t``.
    """

    names: tuple[str, ...]
    matrices: np.ndarray
    cam_from_world: np.ndarray
    translations: np.ndarray

    @classmethod
    def from_poses(
        cls, names: Sequence[str], matrices: np.ndarray, world_from_camera: np.ndarray, centres: np.ndarray
    ) -> "Calibration":
        """Cameras given by ``(K, 3, 3)`` world-from-camera rotations and ``(K, 3)`` centres (metres)."""
        cam_from_world = np.swapaxes(np.asarray(world_from_camera, dtype=np.float64), -1, -2)
        translations = -np.einsum("kij,kj->ki", cam_from_world, np.asarray(centres, dtype=np.float64))
        return cls(tuple(names), np.asarray(matrices, dtype=np.float64), cam_from_world, translations)

    def projections(self) -> np.ndarray:
        """``(K, 3, 4)`` pixel projection matrices ``K [R | t]``."""
        return self.matrices @ np.concatenate([self.cam_from_world, self.translations[:, :, None]], axis=-1)

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """``(K, ..., 3)`` camera-frame coordinates of ``(..., 3)`` world points."""
        extra = (1,) * (points.ndim - 1)
        r = self.cam_from_world.reshape((-1,) + extra + (3, 3))
        t = self.translations.reshape((-1,) + extra + (3,))
        return np.einsum("k...ij,...j->k...i", r, points) + t


def read_calibration(path: str | Path) -> Calibration:
    """Read a Pose2Sim calibration TOML (``[cam_NN]`` tables with ``matrix``, ``rotation``, ``translation``)."""
    path = Path(path)
    try:
        with open(path, "rb") as handle:
            tables = tomllib.load(handle)
    except (OSError, tomllib.TOMLDecodeError) as error:
        raise InputError(f"cannot read calibration ({error})", path) from error
    cams = [(name, t) for name, t in tables.items() if isinstance(t, dict) and "matrix" in t]
    if not cams:
        raise InputError("no camera tables with a 'matrix' in the calibration", path)
    return Calibration(
        names=tuple(str(t.get("name", name)) for name, t in cams),
        matrices=np.array([t["matrix"] for _, t in cams], dtype=np.float64),
        cam_from_world=Rotation.from_rotvec(np.array([t["rotation"] for _, t in cams], dtype=np.float64)).as_matrix(),
        translations=np.array([t["translation"] for _, t in cams], dtype=np.float64),
    )


def write_calibration(path: str | Path, calibration: Calibration, sizes: np.ndarray) -> None:
    """Write ``calibration`` as a Pose2Sim calibration TOML (no lens distortion) that
    :func:`read_calibration` and Pose2Sim read back; ``sizes`` is ``(K, 2)`` width, height in pixels."""

    def numbers(values: np.ndarray) -> str:
        values = np.asarray(values, dtype=np.float64)
        if values.ndim > 1:
            return "[ " + ", ".join(numbers(v) for v in values) + "]"
        return "[ " + ", ".join(repr(float(v)) for v in values) + "]"

    rotations = Rotation.from_matrix(calibration.cam_from_world).as_rotvec()
    sections = []
    for i, name in enumerate(calibration.names):
        sections.append(
            f'[cam_{i + 1:02d}]\nname = "{name}"\nsize = {numbers(sizes[i])}\nmatrix = {numbers(calibration.matrices[i])}\n'
            f"distortions = [ 0.0, 0.0, 0.0, 0.0]\nrotation = {numbers(rotations[i])}\n"
            f"translation = {numbers(calibration.translations[i])}\nfisheye = false\n"
        )
    sections.append("[metadata]\nadjusted = false\nerror = 0.0\n")
    Path(path).write_text("\n".join(sections))


@dataclass(frozen=True)
class RealRow:
    """One line of the real-recording table: a method on every subset of ``views`` cameras.

    Attributes:
        pa_mpjpe, mpjpe: mean over the subsets, mm.
        pa_range: ``(lowest, highest)`` PA-MPJPE over the subsets, mm.
        subsets: how many camera subsets of that size were evaluated.
        contact_f1: mean foot-contact F1 over the subsets (NaN: the method gives no contacts).
    """

    trial: str
    detections: str
    method: str
    views: int
    pa_mpjpe: float
    mpjpe: float
    frames: int
    pa_range: tuple[float, float] = (float("nan"), float("nan"))
    subsets: int = 1
    contact_f1: float = float("nan")


def _hip_relative(points: np.ndarray) -> np.ndarray:
    return points - points[..., list(_HIPS), :].mean(-2, keepdims=True)


def limb_reference(trc: TrcMarkers) -> np.ndarray:
    """``(T, 12, 3)`` TRC limb markers (:data:`LIMB_JOINTS` order) in the calibration world."""
    index = [trc.names.index(m) for m, _ in LIMB_JOINTS]
    return trc.positions[:, index] @ CALIBRATION_FROM_TRC.T


def reference_contacts(trc: TrcMarkers) -> np.ndarray:
    """``(T, 2)`` bool foot contacts (left, right) of a TRC: a foot is planted where its heel or big
    toe moves slower than :data:`PLANTED_SPEED` (:func:`flex2anim.cleanup.foot_speeds`) within
    :data:`PLANTED_HEIGHT` of the floor, the 5th percentile of the trial's foot marker heights."""
    index = [[trc.names.index(m) for m in foot] for foot in FOOT_MARKERS]
    feet = trc.positions[:, np.ravel(index)] @ CALIBRATION_FROM_TRC.T  # (T, 4, 3), Z up
    floor = np.nanpercentile(feet[..., 2], 5)
    planted = (foot_speeds(feet, trc.rate) < PLANTED_SPEED) & (feet[..., 2] < floor + PLANTED_HEIGHT)
    return planted.reshape(len(feet), 2, 2).any(-1)


def flex_limb_points(
    model: torch.nn.Module, joints: np.ndarray, widths: np.ndarray, heights: np.ndarray, fps: float
) -> tuple[np.ndarray, np.ndarray]:
    """``(K, T, 12, 3)`` root-relative camera-frame limb joints predicted by the model from
    ``(K, T, 19, 3)`` pixel keypoints at ``fps`` (no calibration involved; the network runs at
    its training rate, ``flex2anim.resample``), and its ``(T, 2)`` foot contact probabilities."""
    from dataclasses import replace

    from flex2anim.inference import predict
    from flex2anim.model import rotations_to_points
    from flex2anim.normalize import model_inputs
    from flex2anim.resample import resample_outputs, to_model_rate

    view_mask = np.nan_to_num(joints[..., 2]).reshape(len(joints), -1).max(1) > 0
    net_joints, back = to_model_rate(joints, fps, float(getattr(model, "fps", fps)))
    inputs = model_inputs(net_joints, widths, heights)
    device = next(model.parameters()).device
    raw = predict(model, inputs, view_mask, np.nan_to_num(net_joints[..., 2]).mean(axis=(0, 2)), device=device)
    if back is not None:
        raw = replace(raw, **resample_outputs(raw, back))
    points = rotations_to_points(
        torch.as_tensor(raw.local_rotations[None]), torch.as_tensor(raw.root_rotations[None]),
        torch.as_tensor(raw.bone_lengths[None]),
    )[0].double().numpy()
    return points[:, :, list(metrics.EVAL_POINTS)][:, :, LIMB_INPUT], raw.contacts


def flex_refined_limb_points(
    model: torch.nn.Module, joints: np.ndarray, widths: np.ndarray, heights: np.ndarray, fps: float,
    options: "RefineOptions | None" = None,
) -> tuple[np.ndarray, "Refinement"]:
    """``(K, T, 12, 3)`` root-relative camera-frame limb joints after the multi-view refinement
    (default focal, reference view 0; no calibration involved), and the refinement itself."""
    from flex2anim.inference import image_unit_keypoints, network_answer
    from flex2anim.normalize import DEFAULT_FOCAL
    from flex2anim.refine import refine

    device = next(model.parameters()).device
    answer = network_answer(model, joints, widths, heights, DEFAULT_FOCAL, device=device, fps=fps)
    result = refine(answer, image_unit_keypoints(joints, widths, heights), np.maximum(widths, heights), fps,
                    np.full(len(joints), DEFAULT_FOCAL), 0, options)
    limbs = result.camera_points(relative=True)[:, :, list(metrics.EVAL_POINTS)][:, :, LIMB_INPUT]
    return limbs, result


def triangulate_calibrated(joints: np.ndarray, calibration: Calibration, views: Sequence[int] | None = None) -> np.ndarray:
    """``(T, 19, 3)`` input joints in the calibration world (metres) from ``(K, T, 19, 3)`` pixel
    keypoints of the calibration's cameras ``views`` (default: all, in order; in its image frames),
    by confidence-weighted DLT (:func:`flex2anim.triangulation.triangulate`; lens distortion ignored)."""
    projections = calibration.projections()
    projections = projections if views is None else projections[list(views)]
    if len(projections) != len(joints):
        raise ValueError(f"{len(joints)} views of keypoints for {len(projections)} cameras")
    return triangulate(joints[..., :2], joints[..., 2], projections[:, None])


def _subsets_row(trial: str, detections: str, method: str, views: int, scores: Sequence[tuple[float, ...]],
                 frames: int) -> RealRow:
    """A row of the means over camera subsets of ``(PA-MPJPE, MPJPE[, contact F1])`` scores."""
    pa = [score[0] for score in scores]
    f1 = [score[2] for score in scores] if len(scores[0]) > 2 else [float("nan")]
    return RealRow(trial, detections, method, views, float(np.mean(pa)), float(np.mean([score[1] for score in scores])),
                   frames, (float(np.min(pa)), float(np.max(pa))), len(scores), float(np.mean(f1)))


def limb_scores(pred_cam: np.ndarray, reference: np.ndarray, calibration: Calibration,
                views: Sequence[int] | None = None) -> tuple[float, float]:
    """PA-MPJPE and hip-relative MPJPE (mm) of ``(V, T, 12, 3)`` limb joints in the frames of the
    cameras ``views`` (default: the first ``V``) against ``(T, 12, 3)`` reference limb joints in the
    calibration world."""
    views = list(range(len(pred_cam))) if views is None else list(views)
    ref_cam = calibration.to_camera(reference)[views]
    pa = metrics.pa_mpjpe(pred_cam, ref_cam)
    mpjpe = metrics.mpjpe(_hip_relative(pred_cam), _hip_relative(ref_cam), root=None)
    return pa, mpjpe


def _scores(pred_cam: np.ndarray | None, pred_world: np.ndarray | None, reference: np.ndarray, calibration: Calibration,
            views: Sequence[int]) -> tuple[float, float]:
    """:func:`limb_scores` of camera-frame or world predictions in the cameras ``views`` (indices)."""
    if pred_cam is None:
        pred_cam = calibration.to_camera(pred_world)[list(views)]
    return limb_scores(pred_cam, reference, calibration, views)


def _contact_f1(probabilities: np.ndarray, truth: np.ndarray | None) -> float:
    """Contact F1 of ``(T, 2)`` probabilities against ``(T, 2)`` labels (NaN without labels)."""
    return float("nan") if truth is None else metrics.contact_f1(probabilities, truth)


def evaluate_trial(
    trial: Path, calibration: Calibration, model: torch.nn.Module | None, view_counts: Sequence[int] = (1, 2, 4),
    refine: bool = True,
) -> list[RealRow]:
    """The model (raw, and refined with 2+ views) on every subset of ``view_counts`` cameras, and DLT
    with the real calibration, on both detection sets of one trial."""
    from flex2anim.keypoints import load_keypoints, to_input_joints

    trc_files = sorted(p for p in (trial / "pose-3d").glob("*.trc") if "filt" not in p.name)
    if not trc_files:
        raise InputError("no unfiltered TRC reference in pose-3d/", trial)
    trc = read_trc(trc_files[0])
    reference = limb_reference(trc)
    # Foot contacts from Pose2Sim's filtered triangulation, where the trial has one (else no contact F1).
    filtered = sorted(p for p in (trial / "pose-3d").glob("*_filt_butterworth.trc"))
    planted = reference_contacts(read_trc(filtered[0])) if filtered else None
    rows = []
    for detections in ("pose-associated", "pose"):
        clip = load_keypoints([trial / detections], fps=trc.rate)
        joints = to_input_joints(clip)
        frames = min([joints.shape[1], len(reference)] + ([] if planted is None else [len(planted)]))
        joints, ref = joints[:, :frames], reference[:frames]
        truth = None if planted is None else planted[:frames]

        widths = np.array([v.width for v in clip.views], dtype=np.float64)
        heights = np.array([v.height for v in clip.views], dtype=np.float64)
        if model is not None:
            for k in view_counts:
                if k > len(joints):
                    continue
                raw, refined = [], []
                for subset in itertools.combinations(range(len(joints)), k):
                    views = list(subset)
                    pred, probabilities = flex_limb_points(model, joints[views], widths[views], heights[views], clip.fps)
                    raw.append(_scores(pred, None, ref, calibration, views) + (_contact_f1(probabilities, truth),))
                    if refine and k >= 2:
                        pred, result = flex_refined_limb_points(model, joints[views], widths[views], heights[views], clip.fps)
                        refined.append(_scores(pred, None, ref, calibration, views) + (_contact_f1(result.contacts, truth),))
                for method, scores in (("FLEX", raw), ("FLEX + refinement", refined)):
                    if scores:
                        rows.append(_subsets_row(trial.name, detections, method, k, scores, frames))
        for k in sorted({k for k in view_counts if 2 <= k <= len(joints)}):
            dlt, ik = [], []
            for subset in itertools.combinations(range(len(joints)), k):
                views = list(subset)
                world = triangulate_calibrated(joints[views], calibration, views)
                dlt.append(_scores(None, world[:, LIMB_INPUT], ref, calibration, views))
                # What an answer in flex2anim's form (one symmetric skeleton, constant bone lengths)
                # costs against the reference, a free triangulation: the canonical skeleton fitted to those points.
                fitted = fit_skeleton(world[:, : len(metrics.EVAL_POINTS)]).points[:, list(metrics.EVAL_POINTS)]
                ik.append(_scores(None, fitted[:, LIMB_INPUT], ref, calibration, views))
            rows.append(_subsets_row(trial.name, detections, "DLT, real calibration", k, dlt, frames))
            rows.append(_subsets_row(trial.name, detections, "DLT + IK, real calibration", k, ik, frames))
        every = list(range(len(joints)))
        # The same skeleton fitted to the reference itself: one answer of that form (the best is closer).
        targets = np.full((frames, len(metrics.EVAL_POINTS), 3), np.nan)
        targets[:, LIMB_INPUT] = ref
        closest = fit_skeleton(targets).points[:, list(metrics.EVAL_POINTS)][:, LIMB_INPUT]
        rows.append(RealRow(trial.name, detections, "IK on the reference", len(joints),
                            *_scores(None, closest, ref, calibration, every), frames))
    return rows


def evaluate_demo(model: torch.nn.Module | None, folder: Path | None = None, view_counts: Sequence[int] = (1, 2, 4),
                  refine: bool = True) -> list[RealRow]:
    """:func:`evaluate_trial` on every trial of the demo session."""
    folder = folder or demo_folder()
    calibration_files = sorted(folder.glob("*Calibration*/*.toml"))
    if not calibration_files:
        raise InputError("no calibration TOML found", folder)
    calibration = read_calibration(calibration_files[0])
    trials = sorted(p.parent for p in folder.glob("*/*/pose-3d"))
    if not trials:
        raise InputError("no trial with a pose-3d folder", folder)
    return [row for trial in trials for row in evaluate_trial(trial, calibration, model, view_counts, refine)]


def real_rows_markdown(rows: Sequence[RealRow]) -> str:
    """The real-recording rows as a Markdown table."""
    body = [
        [r.trial, r.detections, r.method, str(r.views), f"{r.pa_mpjpe:.1f}",
         "–" if r.subsets < 2 else f"{r.pa_range[0]:.1f}–{r.pa_range[1]:.1f}", str(r.subsets), f"{r.mpjpe:.1f}",
         "–" if np.isnan(r.contact_f1) else f"{r.contact_f1:.2f}", str(r.frames)]
        for r in rows
    ]
    return markdown_table(["Trial", "Detections", "Method", "K", "PA-MPJPE (mm)", "PA range over subsets (mm)", "Subsets",
                           "MPJPE, hip-relative (mm)", "Contact F1", "Frames"], body)
