"""The evaluation suite: the FLEX model and the camera-based baselines on the same samples.

A *sample* is a dict of numpy arrays with the keys of ``flex2anim.data`` validation samples
(``K`` views, ``T`` frames; see :mod:`flex2anim.evaluation.synthetic`).  Every method turns a
sample into a :class:`MethodOutput`: the 19 evaluation points (``metrics.EVAL_POINTS``) in every
camera frame it reconstructs, absolute (metres), plus contacts and camera rotations where it has
them.  :func:`evaluate_setting` runs the methods on the samples of one setting (views, detector
noise, static or moving cameras) and returns one :class:`report.MetricRow` per method.

Methods
-------
* ``FLEX``: the network on all ``K`` views (needs no camera); ``FLEX, view 0 only``: on view 0
  alone (K = 1), evaluated in that view.  Its camera-frame root positions use the true focal
  length (only the foot skate looks at absolute positions).
* ``DLT, exact cameras``: confidence-weighted DLT with the true calibration (upper bound).
* ``DLT, cameras ±3 %`` / ``±4 %``: the calibration perturbed (``camera_perturbation``).
* ``DLT, estimated cameras``: cameras from the 2D keypoints alone (``essential``), known
  intrinsics; points that reproject more than :data:`MAX_REPROJECTION` off count as missing; the
  scale is set so that the median total length of the evaluation bones equals the default adult
  skeleton's (the prior a user without calibration has), and frames whose body is then under half
  or over twice that size count as missing (failed estimates).
* ``DLT + IK``: DLT with the exact cameras, then the canonical skeleton fitted (``ik_baseline``).

A method may have *variants*: rows scored from its same outputs changed after the fact, such as
``FLEX + refinement, height given`` (:func:`with_true_height`: what ``flex2anim run --body-height``
does with the person's true height; no uncalibrated camera measures absolute size).

The foot skate is measured in the world: every method's camera-frame points are taken to the
world through the true camera poses (so a moving camera does not move the feet).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import TYPE_CHECKING, Callable, Sequence

import numpy as np
import torch

from flex2anim.arrays import tensor_to_numpy
from flex2anim.camera import camera_to_world, world_to_camera
from flex2anim.evaluation import metrics
from flex2anim.evaluation.camera_perturbation import perturb_cameras
from flex2anim.epipolar import estimate_cameras, normalised_points
from flex2anim.evaluation.ik_baseline import fit_skeleton
from flex2anim.evaluation.report import MetricRow
from flex2anim.triangulation import (
    project, projection_matrices, triangulate,
)
from flex2anim.kinematics import rest_height, rest_positions
from flex2anim.skeleton import Skeleton

if TYPE_CHECKING:
    from flex2anim.refine import RefineOptions

Sample = dict[str, np.ndarray]
_EVAL = list(metrics.EVAL_POINTS)
_H36M = slice(0, metrics.NUM_H36M)
_WORLD_UP = np.array([0.0, 1.0, 0.0])
#: Largest reprojection error (normalised image units, about 5 % of the focal length) of a point
#: triangulated with estimated cameras; points beyond it count as missing.
MAX_REPROJECTION = 0.05
#: Frames per independent camera estimate when the cameras move.
MOVING_WINDOW = 16


@dataclass(frozen=True)
class MethodOutput:
    """One method's reconstruction of one sample.

    Attributes:
        points: ``(V, T, 19, 3)`` evaluation points in the frames of views ``0 .. V-1``, metres,
            absolute (camera frame, x right, y down, z forward); NaN where not reconstructed.
        contacts: ``(T, 2)`` predicted contact probabilities, or ``None``.
        camera_rotations: ``(V, T, 3, 3)`` rotations sharing one world factor (camera-from-world,
            or the root's rotation in each camera) for the relative camera rotation, or ``None``.
        seconds: time the method took on the sample.
        focal: ``(V,)`` estimated focal lengths in image units, or ``None`` (not estimated).
        body_height: the T-pose height of the method's skeleton, metres (``kinematics.rest_height``),
            or ``None`` (no skeleton).
    """

    points: np.ndarray
    contacts: np.ndarray | None
    camera_rotations: np.ndarray | None
    seconds: float
    focal: np.ndarray | None = None
    body_height: float | None = None


Method = Callable[[Sample, np.random.Generator], MethodOutput]


Variant = Callable[[MethodOutput, Sample], MethodOutput]


@dataclass(frozen=True)
class MethodSpec:
    """A named method, the fewest views it needs, and its variants: ``(name, change)`` pairs, each
    a row of its own scored from the method's outputs changed by ``change`` (no second run)."""

    name: str
    run: Method
    min_views: int = 1
    variants: tuple[tuple[str, Variant], ...] = ()


def body_height(bone_lengths: np.ndarray) -> float:
    """The T-pose height of the canonical skeleton with ``(NUM_BONES,)`` bone lengths, metres (``kinematics.rest_height``)."""
    return rest_height(Skeleton.from_bone_lengths(np.asarray(bone_lengths, dtype=np.float64)))


def true_body_height(sample: Sample) -> float:
    """The T-pose height of the sample's body, metres."""
    return body_height(sample["bone_lengths"])


def with_true_height(output: MethodOutput, sample: Sample) -> MethodOutput:
    """``output`` scaled to the sample's true body height: every camera-frame point times
    ``true / estimated`` height, as ``flex2anim run --body-height`` scales the skeleton, the root
    tracks and the cameras (``flex2anim.refine.scaled``; rotations and every view's 2D unchanged)."""
    if output.body_height is None:
        raise ValueError("with_true_height needs an output with a body height")
    return replace(output, points=output.points * (true_body_height(sample) / output.body_height))


def gt_points(sample: Sample) -> np.ndarray:
    """``(K, T, 19, 3)`` absolute camera-frame ground-truth evaluation points, metres."""
    points = np.asarray(sample["points_camera"], dtype=np.float64)[:, :, _EVAL]
    return points + np.asarray(sample["root_camera"], dtype=np.float64)[:, :, None]


def _cameras(sample: Sample) -> tuple[np.ndarray, np.ndarray]:
    return (np.asarray(sample["camera_rotations"], dtype=np.float64), np.asarray(sample["camera_centres"], dtype=np.float64))


def _triangulate_world(sample: Sample, rotations: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """``(T, 19, 3)`` world points by DLT of the sample's keypoints through the given cameras."""
    keypoints = np.asarray(sample["keypoints_px"], dtype=np.float64)
    projections = projection_matrices(rotations, centres, sample["focal_px"], np.asarray(sample["principal_px"])[:, None])
    return triangulate(keypoints[..., :2], keypoints[..., 2], projections)


def _in_views(world: np.ndarray, rotations: np.ndarray, centres: np.ndarray) -> np.ndarray:
    return world_to_camera(np.broadcast_to(world, rotations.shape[:2] + world.shape[1:]), rotations, centres)


def dlt_exact(sample: Sample, rng: np.random.Generator) -> MethodOutput:
    """DLT with the true cameras."""
    start = time.perf_counter()
    rotations, centres = _cameras(sample)
    points = _in_views(_triangulate_world(sample, rotations, centres), rotations, centres)
    return MethodOutput(points, None, np.swapaxes(rotations, -1, -2), time.perf_counter() - start)


def dlt_perturbed(sigma: float) -> Method:
    """DLT with the true cameras perturbed by ``sigma`` (e.g. 0.03), one draw per camera and sample."""

    def run(sample: Sample, rng: np.random.Generator) -> MethodOutput:
        start = time.perf_counter()
        rotations, centres = _cameras(sample)
        reference = np.asarray(sample["root_camera"], dtype=np.float64)
        subject = np.einsum("tij,tj->ti", rotations[0], reference[0]) + centres[0]
        noisy = perturb_cameras(rotations, centres, subject.mean(0), sigma, rng)
        world = _triangulate_world(sample, noisy.world_from_camera, noisy.centres)
        points = _in_views(world, noisy.world_from_camera, noisy.centres)
        return MethodOutput(points, None, np.swapaxes(noisy.world_from_camera, -1, -2), time.perf_counter() - start)

    return run


@lru_cache(maxsize=1)
def _default_bone_total() -> float:
    """Total length (m) of the evaluation bones of the default adult skeleton."""
    return float(metrics.bone_lengths_of(rest_positions(Skeleton.from_bone_lengths())[_EVAL]).sum())


def _prior_scale(totals: np.ndarray) -> float:
    """Scale making the median of ``totals`` (total evaluation-bone lengths) the adult default's."""
    finite = totals[np.isfinite(totals)]
    return _default_bone_total() / float(np.median(finite)) if finite.size else float("nan")


def dlt_estimated(sample: Sample, rng: np.random.Generator) -> MethodOutput:
    """DLT with cameras estimated from the keypoints (essential matrices), scale from the prior."""
    start = time.perf_counter()
    keypoints = np.asarray(sample["keypoints_px"], dtype=np.float64)
    views, frames = keypoints.shape[:2]
    moving = not np.allclose(sample["camera_centres"], np.asarray(sample["camera_centres"])[:, :1], atol=1e-6)
    try:
        cams = estimate_cameras(
            keypoints, sample["focal_px"], sample["principal_px"], rng, window=MOVING_WINDOW if moving else None
        )
    except ValueError:
        nan = np.full((views, frames, len(_EVAL), 3), np.nan)
        return MethodOutput(nan, None, None, time.perf_counter() - start)
    projections = cams.projections() if moving else cams.projections()[:, None]
    projections = np.broadcast_to(projections, (views, frames, 3, 4))
    rotations, translations = projections[..., :3], projections[..., 3]
    normalised = normalised_points(keypoints[..., :2], sample["focal_px"], np.asarray(sample["principal_px"])[:, None])
    ref = triangulate(normalised, keypoints[..., 2], projections)  # (T, 19, 3) camera-0 frame
    seen = keypoints[..., 2] > 0
    error = np.linalg.norm(project(ref[None], projections) - normalised, axis=-1)
    ref[np.any(seen & ~(error < MAX_REPROJECTION), axis=0)] = np.nan  # inconsistent with the cameras
    totals = metrics.bone_lengths_of(ref).sum(-1)
    # one unknown scale per estimate: per window for moving cameras, per clip for static ones
    window = np.arange(frames) // MOVING_WINDOW if moving else np.zeros(frames, dtype=int)
    scale = np.ones(frames)
    for w in np.unique(window):
        scale[window == w] = _prior_scale(totals[window == w])
    size = totals * scale / _default_bone_total()
    ref[~((size > 0.5) & (size < 2.0))] = np.nan  # a body half or twice its estimate's size: a failed frame
    ref = ref * scale[:, None, None]
    points = np.einsum("ktij,tpj->ktpi", rotations, ref) + (translations * scale[None, :, None])[:, :, None]
    return MethodOutput(points, None, rotations, time.perf_counter() - start)


def dlt_ik(sample: Sample, rng: np.random.Generator) -> MethodOutput:
    """DLT with the true cameras, then the canonical skeleton fitted to the points."""
    start = time.perf_counter()
    rotations, centres = _cameras(sample)
    world = _triangulate_world(sample, rotations, centres)
    fit = fit_skeleton(world)
    points = _in_views(fit.points[:, _EVAL], rotations, centres)
    return MethodOutput(points, None, np.swapaxes(rotations, -1, -2), time.perf_counter() - start)


def flex_method(model: torch.nn.Module, device: torch.device | str = "cpu", first_view_only: bool = False) -> Method:
    """The FLEX network on the sample's views (or on view 0 alone)."""

    def run(sample: Sample, rng: np.random.Generator) -> MethodOutput:
        views = 1 if first_view_only else len(sample["view_mask"])
        start = time.perf_counter()
        inputs = torch.as_tensor(np.asarray(sample["inputs"])[None, :views], dtype=torch.float32, device=device)
        mask = torch.as_tensor(np.asarray(sample["view_mask"], dtype=bool)[None, :views], device=device)
        focal = np.asarray(sample["focal_px"], dtype=np.float64)[:views] / np.asarray(sample["image_size"], dtype=np.float64)[:views].max(-1)[:, None]
        with torch.inference_mode():
            out = model(inputs, mask)
            relative = tensor_to_numpy(out.points_camera()[0])[:, :, _EVAL]
            root = tensor_to_numpy(out.root_positions(inputs, torch.as_tensor(focal[None], device=device))[0])
        seconds = time.perf_counter() - start
        return MethodOutput(
            relative + root[:, :, None],
            tensor_to_numpy(out.contacts[0]),
            tensor_to_numpy(out.root_rotations[0]),
            seconds,
        )

    return run


def flex_refined_method(model: torch.nn.Module, device: torch.device | str = "cpu", options: "RefineOptions | None" = None) -> Method:
    """The FLEX network on all views, then the self-calibrating refinement (:mod:`flex2anim.refine`)
    with no camera given: the default focal length as the start, the reference view 0."""
    from flex2anim.inference import image_unit_keypoints, network_answer
    from flex2anim.normalize import DEFAULT_FOCAL
    from flex2anim.refine import RefineOptions, refine

    options = options or RefineOptions()

    def run(sample: Sample, rng: np.random.Generator) -> MethodOutput:
        start = time.perf_counter()
        joints = np.asarray(sample["keypoints_px"], dtype=np.float64)
        size = np.asarray(sample["image_size"], dtype=np.float64)
        views = len(joints)
        fps = float(sample.get("fps", 30.0))
        answer = network_answer(model, joints, size[:, 0], size[:, 1], DEFAULT_FOCAL, device=device, fps=fps)
        result = refine(answer, image_unit_keypoints(joints, size[:, 0], size[:, 1]), size.max(-1),
                        fps, np.full(views, DEFAULT_FOCAL), 0, options)
        return MethodOutput(result.camera_points()[:, :, _EVAL], result.contacts.astype(np.float64), result.root_rotations,
                            time.perf_counter() - start, result.focal, body_height(result.bone_lengths))

    return run


def default_methods(model: torch.nn.Module | None, device: torch.device | str = "cpu", ik: bool = True) -> list[MethodSpec]:
    """The methods of the benchmark, FLEX first (left out without a model), IK optional (slow)."""
    specs = []
    if model is not None:
        specs += [MethodSpec("FLEX", flex_method(model, device)), MethodSpec("FLEX, view 0 only", flex_method(model, device, True), 2),
                  MethodSpec("FLEX + refinement", flex_refined_method(model, device), 2,
                             (("FLEX + refinement, height given", with_true_height),))]
    specs += [
        MethodSpec("DLT, exact cameras", dlt_exact, 2),
        MethodSpec("DLT, cameras ±3 %", dlt_perturbed(0.03), 2),
        MethodSpec("DLT, cameras ±4 %", dlt_perturbed(0.04), 2),
        MethodSpec("DLT, estimated cameras", dlt_estimated, 2),
    ]
    if ik:
        specs.append(MethodSpec("DLT + IK, exact cameras", dlt_ik, 2))
    return specs


def score(outputs: Sequence[MethodOutput], samples: Sequence[Sample]) -> dict[str, float]:
    """All metrics of one method over the samples of one setting (same ``K`` and ``T``); see
    :data:`flex2anim.evaluation.report.COLUMNS` for the keys and units."""
    pred = np.stack([o.points for o in outputs])  # (S, V, T, 19, 3)
    views = pred.shape[1]
    gt = np.stack([gt_points(s)[:views] for s in samples])
    contacts_gt = np.stack([np.asarray(s["contacts"]) for s in samples])  # (S, T, 2)
    world_from_camera = np.stack([np.asarray(s["camera_rotations"], dtype=np.float64)[:views] for s in samples])
    centres = np.stack([np.asarray(s["camera_centres"], dtype=np.float64)[:views] for s in samples])
    world = camera_to_world(pred, world_from_camera, centres)
    frames = pred.shape[0] * pred.shape[2]
    values = {
        "mpjpe": metrics.mpjpe(pred[..., _H36M, :], gt[..., _H36M, :]),
        "pa_mpjpe": metrics.pa_mpjpe(pred[..., _H36M, :], gt[..., _H36M, :]),
        "n_mpjpe": metrics.n_mpjpe(pred[..., _H36M, :], gt[..., _H36M, :]),
        "accel": metrics.acceleration_error(pred[..., _H36M, :], gt[..., _H36M, :]),
        "bone": metrics.bone_length_error(pred, gt),
        "asym": metrics.left_right_asymmetry(pred),
        "skate": metrics.foot_skate(world, np.broadcast_to(contacts_gt[:, None], pred.shape[:3] + (2,)), _WORLD_UP),
        "contact_f1": float("nan"),
        "cam_rot": float("nan"),
        "focal": float("nan"),
        "missing": float(100.0 * np.mean(~np.isfinite(pred).all(-1))),
        "fps": frames / max(sum(o.seconds for o in outputs), 1e-9),
    }
    if all(o.contacts is not None for o in outputs):
        values["contact_f1"] = metrics.contact_f1(np.stack([o.contacts for o in outputs]), contacts_gt)
    if all(o.focal is not None for o in outputs):
        truth = np.concatenate([np.asarray(s["focal_px"], dtype=np.float64)[:views, 0]
                                / np.asarray(s["image_size"], dtype=np.float64)[:views].max(-1) for s in samples])
        values["focal"] = float(100.0 * np.mean(np.abs(np.concatenate([o.focal for o in outputs]) / truth - 1.0)))
    if views >= 2 and all(o.camera_rotations is not None for o in outputs):
        cams = np.moveaxis(np.stack([o.camera_rotations for o in outputs]), 1, 0)  # (V, S, T, 3, 3)
        truth = np.moveaxis(np.stack([np.swapaxes(s["camera_rotations"][:views], -1, -2) for s in samples]), 1, 0)
        values["cam_rot"] = metrics.relative_rotation_error(cams, truth.astype(np.float64))
    return values


#: A sample counts as made worse by a method when its MPJPE exceeds another's by more than this, mm.
WORSE_MM = 1.0


def sample_mpjpe(outputs: Sequence[MethodOutput], samples: Sequence[Sample]) -> list[float]:
    """Each sample's MPJPE on its own (mm), as :func:`score` measures it."""
    return [score([output], [sample])["mpjpe"] for output, sample in zip(outputs, samples)]


def made_worse(before: Sequence[float], after: Sequence[float]) -> int:
    """How many samples' MPJPE (mm) went from ``before`` to more than :data:`WORSE_MM` above it in ``after``."""
    return sum(a > b + WORSE_MM for b, a in zip(before, after))


def evaluate_setting(
    samples: Sequence[Sample], methods: Sequence[MethodSpec], views: int, noise: bool, moving: bool, seed: int
) -> list[MetricRow]:
    """Run every method that can run with ``views`` views on the samples; one row per method.

    The random draws of a method (perturbations, RANSAC) come from ``default_rng([seed, i])`` for
    sample ``i``, the same for every method, so a run is reproducible and the 3 % and 4 %
    perturbations are the same draws at two scales.
    """
    rows = []
    for spec in methods:
        if views < spec.min_views:
            continue
        outputs = [spec.run(s, np.random.default_rng([seed, i])) for i, s in enumerate(samples)]
        rows.append(MetricRow(method=spec.name, views=views, noise=noise, moving=moving, values=score(outputs, samples)))
        for name, change in spec.variants:
            changed = [change(output, sample) for output, sample in zip(outputs, samples)]
            rows.append(MetricRow(method=name, views=views, noise=noise, moving=moving, values=score(changed, samples)))
    return rows
