"""Inference: a trained FLEX model on a whole multi-view clip, to one cleaned-up :class:`Motion`.

Pipeline: pixel keypoints ``(K, T, 19, 3)`` -> :func:`flex2anim.normalize.model_inputs` -> the
network on the whole clip (one batch; very long clips in chunks with context on both sides, so
memory stays bounded) -> :class:`RawPrediction` -> frames a view saw too little of repaired by
interpolation (:func:`reliable_frames`, :func:`repair_prediction`) -> skeleton, shared local rotations, per-camera
root tracks and contacts -> world alignment (:mod:`flex2anim.world`) -> clean-up
(:mod:`flex2anim.cleanup`).

Per-camera root positions: the network predicts the root depth as ``z / f'`` (metres, ``f'`` the
focal length in image units); with the 2D pelvis ``(u, v)`` in image units the root is at
``(u, v, f') * z / f'`` in the camera frame (x right, y down, z forward).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Callable, Sequence

import numpy as np
import torch
from scipy.ndimage import median_filter
from scipy.spatial.transform import Rotation, Slerp

from flex2anim.arrays import tensor_to_numpy
from flex2anim.cleanup import CleanupOptions, contact_labels, lift_above_floor, remove_foot_skate, smooth_motion_rotations
from flex2anim.errors import InputError
from flex2anim.floor import sole_heights
from flex2anim.kinematics import skeleton_points_chunked
from flex2anim.motion import CameraTracks, Motion
from flex2anim.normalize import CENTRE_CHANNELS, DEFAULT_FOCAL, model_inputs, pixels_to_image_units
from flex2anim.refine import NetworkAnswer, Refinement, RefineOptions, refine, scaled_to_height
from flex2anim.resample import resample_outputs, to_model_rate
from flex2anim.rotations import matrix_to_quat, quat_make_continuous
from flex2anim.skeleton import FOOT_JOINTS, INPUT_JOINT_NAMES, MIN_BONE_LENGTH, NUM_BONES, NUM_JOINTS, Skeleton
from flex2anim.world import (
    CAMERA_UP,
    WorldAlignment,
    camera_to_world,
    fit_world_alignment,
    reference_view_index,
    remove_horizontal_root_motion,
)

if TYPE_CHECKING:
    from flex2anim.keypoints import KeypointClip

#: Frames per network call; longer clips are split into chunks of this many frames.
CHUNK_FRAMES = 4096
#: Context frames on each side of a chunk when the model does not tell its receptive field.
DEFAULT_CONTEXT_FRAMES = 256
ROOT_MOTIONS = ("world", "in-place")
#: A view's frame needs this many detected input joints (and a hip) for its per-view outputs to count.
MIN_RELIABLE_JOINTS = 6
#: A per-view root depth this many times off its running median is an outlier.
MAX_DEPTH_RATIO = 2.0
#: Refinement needs this many views (one view gives no multi-view evidence to refine with).
MIN_REFINE_VIEWS = 2
#: Accepted range of a given body height, metres (a value outside it is a unit mistake).
MIN_BODY_HEIGHT, MAX_BODY_HEIGHT = 0.5, 2.8
_HIP_INPUTS = (INPUT_JOINT_NAMES.index("left_hip"), INPUT_JOINT_NAMES.index("right_hip"))


@dataclass(frozen=True)
class RawPrediction:
    """The network's outputs for one clip, numpy float32, cropped and stitched over chunks.

    Attributes:
        local_rotations: ``(T, J, 3, 3)`` local joint rotations shared by all views (joint 0 identity).
        root_rotations: ``(K, T, 3, 3)`` root rotation in each camera frame (x right, y down, z forward).
        root_depth: ``(K, T)`` root depth over focal length ``z / f'``, metres.
        bone_lengths: ``(NUM_BONES,)`` metres (chunks averaged, weighted by frames x confidence).
        contacts: ``(T, 2)`` left/right foot contact probabilities.
    """

    local_rotations: np.ndarray
    root_rotations: np.ndarray
    root_depth: np.ndarray
    bone_lengths: np.ndarray
    contacts: np.ndarray


@dataclass(frozen=True)
class RunOptions:
    """Options of a reconstruction.

    Attributes:
        focal: focal length in image units ``f' = f_px / max(width, height)``, one for all views or
            one per view; it scales the depth axis of the camera-frame root positions.
        reference_view: the view that defines the world frame (name or index), ``None`` = the most
            confident view.
        root_motion: ``"world"`` or ``"in-place"`` (horizontal root translation removed).
        cleanup: the clean-up steps.
        refine: the multi-view refinement (:mod:`flex2anim.refine`), ``None`` = the network's raw answer.
        body_height: the person's standing height in metres (the T-pose's, toes to head top): the whole
            reconstruction (skeleton, root tracks, cameras) is scaled to it; ``None`` keeps the
            network's estimate.  Uncalibrated cameras cannot measure absolute size (a person twice
            as large twice as far away looks the same), so only this fixes it.
    """

    focal: float | tuple[float, ...] = DEFAULT_FOCAL
    reference_view: str | int | None = None
    root_motion: str = "world"
    cleanup: CleanupOptions = field(default_factory=CleanupOptions)
    refine: RefineOptions | None = field(default_factory=RefineOptions)
    body_height: float | None = None

    def __post_init__(self) -> None:
        if self.body_height is not None and not MIN_BODY_HEIGHT <= self.body_height <= MAX_BODY_HEIGHT:
            raise InputError(f"body height must be between {MIN_BODY_HEIGHT} and {MAX_BODY_HEIGHT} metres, got {self.body_height}")
        focal = np.asarray(self.focal, dtype=np.float64)
        if focal.ndim > 1 or focal.size == 0 or not (np.all(np.isfinite(focal)) and np.all(focal > 0)):
            raise InputError(f"focal length must be positive (one, or one per view), got {self.focal}")
        if self.root_motion not in ROOT_MOTIONS:
            raise InputError(f"root motion must be one of {', '.join(ROOT_MOTIONS)}, got {self.root_motion!r}")


@dataclass(frozen=True)
class Reconstruction:
    """A reconstructed clip: the motion and how its world frame was chosen.

    Attributes:
        motion: the cleaned-up motion, world frame Y up, floor at ``y = 0``, per-camera tracks set.
        reference_view: index of the view that defined the world frame.
        alignment: reference camera frame -> world.
        refinement: what the refinement did, or ``None`` when it did not run.
    """

    motion: Motion
    reference_view: int
    alignment: WorldAlignment
    refinement: Refinement | None = None


def resolve_device(device: str) -> torch.device:
    """``"auto"`` (CUDA when available, else CPU), ``"cpu"`` or ``"cuda"``/``"cuda:N"``."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device == "cpu" or device.startswith("cuda"):
        if device.startswith("cuda") and not torch.cuda.is_available():
            raise InputError("--device cuda asked for, but no CUDA device is available")
        return torch.device(device)
    raise InputError(f"unknown device {device!r} (use auto, cpu or cuda)")


def _chunks(frames: int, chunk: int, context: int) -> list[tuple[int, int, int, int]]:
    """``(window_start, window_end, core_start, core_end)`` covering ``frames`` in equal cores of at
    most ``chunk`` frames, each window ``context`` frames wider on both sides (within the clip)."""
    count = -(-frames // chunk)
    size = -(-frames // count)
    bounds = []
    for core_start in range(0, frames, size):
        core_end = min(frames, core_start + size)
        bounds.append((max(0, core_start - context), min(frames, core_end + context), core_start, core_end))
    return bounds


def predict(
    model: torch.nn.Module,
    inputs: np.ndarray,
    view_mask: np.ndarray,
    frame_confidence: np.ndarray | None = None,
    device: torch.device | str = "cpu",
    chunk_frames: int = CHUNK_FRAMES,
    context_frames: int | None = None,
    progress: Callable[[int], None] | None = None,
) -> RawPrediction:
    """Run the network on one whole clip.

    Clips longer than ``chunk_frames`` run in chunks, each seen with ``context_frames`` extra
    frames on both sides (default: the model's ``receptive_field`` attribute, else
    :data:`DEFAULT_CONTEXT_FRAMES`) that are then cropped away, so the stitched result equals a
    whole-clip pass wherever the context covers the receptive field.

    Args:
        model: a FLEX network, ``model(inputs (B, K, T, C), view_mask (B, K)) -> FlexOutput``.
        inputs: ``(K, T, C)`` normalised inputs (:func:`flex2anim.normalize.model_inputs`).
        view_mask: ``(K,)`` bool, the views to use.
        frame_confidence: ``(T,)`` mean keypoint confidence, weights the chunks' bone lengths.
        device: where the network runs.
        progress: called with the number of frames done after each chunk.
    """
    views, frames, _ = inputs.shape
    if frames < 1:
        raise ValueError("a clip needs at least one frame")
    if chunk_frames < 1:
        raise ValueError("chunk_frames must be positive")
    if context_frames is None:
        context_frames = int(getattr(model, "receptive_field", DEFAULT_CONTEXT_FRAMES))
    device = torch.device(device)
    confidence = np.ones(frames) if frame_confidence is None else np.asarray(frame_confidence, dtype=np.float64)
    local = np.empty((frames, NUM_JOINTS, 3, 3), dtype=np.float32)
    root_rot = np.empty((views, frames, 3, 3), dtype=np.float32)
    depth = np.empty((views, frames), dtype=np.float32)
    contacts = np.empty((frames, 2), dtype=np.float32)
    bone_sum = np.zeros(NUM_BONES)
    weight_sum = 0.0
    mask = torch.as_tensor(np.asarray(view_mask, dtype=bool)[None], device=device)
    with torch.inference_mode():
        for start, end, core_start, core_end in _chunks(frames, chunk_frames, context_frames):
            window = torch.as_tensor(inputs[None, :, start:end], dtype=torch.float32, device=device)
            out = model(window, mask)
            crop = slice(core_start - start, core_end - start)
            local[core_start:core_end] = out.local_rotations[0, crop].float().cpu().numpy()
            root_rot[:, core_start:core_end] = out.root_rotations[0, :, crop].float().cpu().numpy()
            depth[:, core_start:core_end] = out.root_depth[0, :, crop].float().cpu().numpy()
            contacts[core_start:core_end] = out.contacts[0, crop].float().cpu().numpy()
            weight = (core_end - core_start) * max(float(confidence[core_start:core_end].mean()), 1e-6)
            bone_sum += weight * tensor_to_numpy(out.bone_lengths[0])
            weight_sum += weight
            if progress is not None:
                progress(core_end - core_start)
    return RawPrediction(local, root_rot, depth, (bone_sum / weight_sum).astype(np.float32), contacts)


def reliable_frames(confidences: np.ndarray, root_depth: np.ndarray | None = None) -> np.ndarray:
    """``(K, T)`` bool: frames of each view whose per-view predictions can be trusted.

    A frame is unreliable when the view detected fewer than :data:`MIN_RELIABLE_JOINTS` input
    joints or neither hip (the body size and pelvis are then ill-defined), or, given the predicted
    ``(K, T)`` ``root_depth``, when that depth is more than :data:`MAX_DEPTH_RATIO` times off the
    view's running median (15 frames) of its reliable frames.

    Args:
        confidences: ``(K, T, N)`` input-joint confidences (``skeleton.INPUT_JOINT_NAMES`` order).
        root_depth: ``(K, T)`` predicted ``z / f'``, or ``None``.
    """
    confidences = np.nan_to_num(confidences)
    detected = confidences > 0
    reliable = (detected.sum(axis=-1) >= MIN_RELIABLE_JOINTS) & detected[..., list(_HIP_INPUTS)].any(axis=-1)
    if root_depth is None:
        return reliable
    log_depth = np.log(np.maximum(np.asarray(root_depth, dtype=np.float64), 1e-6))
    frames = np.arange(log_depth.shape[1])
    for view in range(log_depth.shape[0]):
        good = reliable[view]
        if good.sum() < 2:
            continue
        smooth = median_filter(np.interp(frames, frames[good], log_depth[view, good]), size=15, mode="nearest")
        reliable[view] &= np.abs(log_depth[view] - smooth) <= np.log(MAX_DEPTH_RATIO)
    return reliable


def _interpolate_rotations(matrices: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """``(T, ..., 3, 3)`` with the frames where ``keep`` (``(T,)``) is False slerped from the kept ones
    (held at the ends); unchanged when no frame is kept."""
    frames = np.arange(len(keep))
    if keep.all() or not keep.any():
        return matrices
    out = matrices.copy()
    flat = matrices.reshape(len(keep), -1, 3, 3)
    result = out.reshape(len(keep), -1, 3, 3)
    query = np.clip(frames[~keep], frames[keep][0], frames[keep][-1])
    for item in range(flat.shape[1]):
        if keep.sum() == 1:
            result[~keep, item] = flat[keep, item][0]
            continue
        slerp = Slerp(frames[keep], Rotation.from_matrix(flat[keep, item].astype(np.float64)))
        result[~keep, item] = slerp(query).as_matrix()
    return out


def repair_prediction(prediction: RawPrediction, reliable: np.ndarray) -> RawPrediction:
    """Per-view root depth (log-linearly) and root rotation (slerp) of unreliable frames
    interpolated in time from the view's reliable frames; where *no* view is reliable, the shared
    local rotations (slerp) and contacts (linearly) too.

    Args:
        prediction: the raw outputs.
        reliable: ``(K, T)`` bool (:func:`reliable_frames`).
    """
    frames = np.arange(reliable.shape[1])
    depth = prediction.root_depth.copy()
    root_rotations = prediction.root_rotations.copy()
    for view in range(reliable.shape[0]):
        good = reliable[view]
        if good.any() and not good.all():
            log_depth = np.log(np.maximum(depth[view, good].astype(np.float64), 1e-6))
            depth[view] = np.exp(np.interp(frames, frames[good], log_depth))
            root_rotations[view] = _interpolate_rotations(root_rotations[view], good)
    any_view = reliable.any(axis=0)
    local = _interpolate_rotations(prediction.local_rotations, any_view)
    contacts = prediction.contacts.copy()
    if any_view.any() and not any_view.all():
        for foot in range(contacts.shape[1]):
            contacts[:, foot] = np.interp(frames, frames[any_view], contacts[any_view, foot])
    return replace(prediction, local_rotations=local, root_rotations=root_rotations, root_depth=depth, contacts=contacts)


def pelvis_image_units(inputs: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``(K, T, 2)`` 2D pelvis ``(u, v)`` in image units per view and frame.

    Taken from the centre channels of :func:`flex2anim.normalize.model_inputs` (the confidence-
    weighted hip midpoint, the same point the depth target refers to); the frames of a view that
    are not ``valid`` (``(K, T)`` bool, e.g. :func:`reliable_frames`) are linearly interpolated in
    time from its valid ones (a view without any valid frame keeps its centres as they are).

    Args:
        inputs: ``(K, T, C)`` normalised inputs.
        valid: ``(K, T)`` bool.
    """
    centre = inputs[..., CENTRE_CHANNELS].astype(np.float64)
    frames = np.arange(inputs.shape[1])
    out = centre.copy()
    for view in range(inputs.shape[0]):
        good = np.asarray(valid[view], dtype=bool)
        if good.any():
            for axis in range(2):
                out[view, :, axis] = np.interp(frames, frames[good], centre[view, good, axis])
    return out


def camera_root_positions(pelvis: np.ndarray, root_depth: np.ndarray, focal: float | Sequence[float] | np.ndarray) -> np.ndarray:
    """``(K, T, 3)`` root positions in each camera frame, metres: ``(u, v, f') * (z / f')``.

    Args:
        pelvis: ``(K, T, 2)`` 2D pelvis in image units.
        root_depth: ``(K, T)`` predicted ``z / f'``, metres.
        focal: ``f'``, focal length in image units: one for all views, ``(K,)`` one per view, or
            ``(K, T)`` per view and frame (zooming cameras).
    """
    focal = np.asarray(focal, dtype=np.float64)
    focal = np.broadcast_to(focal.reshape(focal.shape + (1,) * (2 - focal.ndim)), pelvis.shape[:-1])
    homogeneous = np.concatenate([pelvis, focal[..., None]], axis=-1)
    return homogeneous * np.asarray(root_depth, dtype=np.float64)[..., None]


def _check_focal_count(options: RunOptions, views: int) -> None:
    if np.ndim(options.focal) == 1 and len(options.focal) != views:
        raise InputError(f"{len(options.focal)} focal lengths given for {views} views")


def network_answer(
    model: torch.nn.Module,
    joints: np.ndarray,
    widths: np.ndarray,
    heights: np.ndarray,
    focal: float | Sequence[float] | np.ndarray = DEFAULT_FOCAL,
    device: torch.device | str = "cpu",
    progress: Callable[[int], None] | None = None,
    fps: float | None = None,
) -> NetworkAnswer:
    """The network on pixel keypoints, unreliable frames repaired, per-view roots in metres.

    Args:
        model: the FLEX network.
        joints: ``(K, T, 19, 3)`` pixel ``x, y`` and confidence, ``skeleton.INPUT_JOINT_NAMES`` order.
        widths, heights: ``(K,)`` image sizes in pixels.
        focal: focal length(s) in image units for the per-view root depths.
        device: where the network runs.
        progress: called with frames done (see :func:`predict`).
        fps: the clip's frame rate: the network sees it resampled to ``model.fps``, its training
            rate, and its outputs come back (``flex2anim.resample``); ``None``: as it is.
    """
    joints = np.asarray(joints, dtype=np.float64)
    confidences = np.nan_to_num(joints[..., 2])
    # One view at a time (views are normalised independently): bounds the float64 temporaries.
    inputs = np.stack([model_inputs(joints[k], widths[k], heights[k]) for k in range(len(joints))])
    view_mask = confidences.reshape(len(joints), -1).max(axis=1) > 0
    rate = None if fps is None else float(getattr(model, "fps", fps))
    net_joints, back = (joints, None) if rate is None else to_model_rate(joints, fps, rate)
    net_inputs = inputs if back is None else np.stack([model_inputs(net_joints[k], widths[k], heights[k]) for k in range(len(joints))])
    prediction = predict(
        model, net_inputs, view_mask, np.nan_to_num(net_joints[..., 2]).mean(axis=(0, 2)), device=device,
        progress=progress if back is None or progress is None else lambda done: progress(round(done * fps / rate)),
    )
    if back is not None:
        prediction = replace(prediction, **resample_outputs(prediction, back))
    reliable = reliable_frames(confidences, prediction.root_depth)
    prediction = repair_prediction(prediction, reliable)
    positions = camera_root_positions(pelvis_image_units(inputs, reliable), prediction.root_depth, focal)
    return NetworkAnswer(
        local_rotations=prediction.local_rotations, bone_lengths=prediction.bone_lengths,
        root_rotations=prediction.root_rotations, root_positions=positions, contacts=prediction.contacts,
        reliable=reliable,
    )


def image_unit_keypoints(joints: np.ndarray, widths: np.ndarray, heights: np.ndarray) -> np.ndarray:
    """``(K, T, N, 3)`` pixel keypoints as image units ``(u, v)`` and confidence (refinement's input)."""
    joints = np.asarray(joints, dtype=np.float64)
    uv = pixels_to_image_units(np.nan_to_num(joints[..., :2]), widths[:, None, None], heights[:, None, None])
    return np.concatenate([uv, np.nan_to_num(joints[..., 2:3])], axis=-1)


def answer_to_motion(
    answer: NetworkAnswer,
    view_names: tuple[str, ...],
    fps: float,
    reference_view: int,
    options: RunOptions,
    refinement: Refinement | None = None,
) -> Reconstruction:
    """Assemble, align and clean up the motion from the network's (or the refined) answer.

    Args:
        answer: local rotations, bone lengths and per-view root tracks for ``K`` views and ``T`` frames.
        view_names: ``K`` names.
        fps: frame rate.
        reference_view: index of the view that defines the world frame.
        options: focal length, root motion and clean-up.
        refinement: the refinement that produced ``answer``, if any (its focal lengths, rigs and
            reprojection errors go into the camera tracks).
    """
    cleanup = options.cleanup
    views = len(view_names)
    _check_focal_count(options, views)
    skeleton = Skeleton.from_bone_lengths(np.maximum(answer.bone_lengths.astype(np.float64), MIN_BONE_LENGTH))
    local = answer.local_rotations
    cam_rotations = answer.root_rotations.astype(np.float64)
    cam_positions = answer.root_positions.astype(np.float64)
    points = skeleton_points_chunked(
        skeleton, local, cam_positions[reference_view], root_rotations=cam_rotations[reference_view]
    )
    labels = contact_labels(
        answer.contacts, cleanup, points[:, list(FOOT_JOINTS)], sole_heights(points, skeleton, CAMERA_UP), fps
    )
    alignment = fit_world_alignment(
        skeleton, local, cam_rotations[reference_view], cam_positions[reference_view], labels,
        use_floor=cleanup.floor, points=points,
    )
    del points
    root_quat, root_positions = camera_to_world(alignment, cam_rotations[reference_view], cam_positions[reference_view])
    rotations = matrix_to_quat(local).astype(np.float64)
    rotations[:, 0] = root_quat
    focal = np.broadcast_to(np.asarray(options.focal, dtype=np.float64), (views,))
    cameras = CameraTracks(
        names=tuple(view_names),
        root_rotations=quat_make_continuous(matrix_to_quat(cam_rotations), dim=1),
        root_positions=cam_positions,
        focal=(focal if refinement is None else refinement.focal).astype(np.float64),
        rig=None if refinement is None else refinement.rig,
        reprojection_px=None if refinement is None else refinement.reprojection_px,
        principal=None if refinement is None else refinement.principal.astype(np.float64),
    )
    motion = Motion(
        skeleton=skeleton,
        rotations=quat_make_continuous(rotations, dim=0),
        root_positions=root_positions,
        fps=float(fps),
        contacts=labels.astype(np.float64) if cleanup.contact_smoothing else answer.contacts.astype(np.float64),
        cameras=cameras,
    )
    if cleanup.foot_lock:
        motion = remove_foot_skate(motion, labels, cleanup)
    if cleanup.floor:
        motion = lift_above_floor(motion)
    motion = smooth_motion_rotations(motion, cleanup.smooth_rotations)
    if options.root_motion == "in-place":
        motion = remove_horizontal_root_motion(motion)
    return Reconstruction(motion=motion, reference_view=reference_view, alignment=alignment, refinement=refinement)


def reconstruct_joints(
    model: torch.nn.Module,
    joints: np.ndarray,
    widths: np.ndarray,
    heights: np.ndarray,
    view_names: tuple[str, ...],
    fps: float,
    options: RunOptions | None = None,
    device: torch.device | str = "cpu",
    progress: Callable[[int], None] | None = None,
) -> Reconstruction:
    """The whole pipeline from pixel keypoints: network, refinement (when ``options.refine`` is set
    and there are at least :data:`MIN_REFINE_VIEWS` views), motion, clean-up.

    Args:
        model: the FLEX network.
        joints: ``(K, T, 19, 3)`` pixel ``x, y`` and confidence, ``skeleton.INPUT_JOINT_NAMES`` order.
        widths, heights: ``(K,)`` image sizes in pixels.
        view_names: ``K`` names.
        fps: frame rate (the network sees the clip resampled to ``model.fps``, its training rate).
        options: see :class:`RunOptions`.
        device: where the network runs.
        progress: called with frames done (see :func:`predict`; the refinement reports as many again).
    """
    options = options or RunOptions()
    _check_focal_count(options, len(view_names))
    joints = np.asarray(joints, dtype=np.float64)
    widths, heights = np.asarray(widths, dtype=np.float64), np.asarray(heights, dtype=np.float64)
    reference = reference_view_index(tuple(view_names), np.nan_to_num(joints[..., 2]), options.reference_view)
    answer = network_answer(model, joints, widths, heights, options.focal, device=device, progress=progress, fps=fps)
    refinement = None
    if options.refine is not None and len(view_names) >= MIN_REFINE_VIEWS:
        refinement = refine(
            answer, image_unit_keypoints(joints, widths, heights), np.maximum(widths, heights), fps,
            np.broadcast_to(np.asarray(options.focal, dtype=np.float64), (len(view_names),)), reference,
            options.refine, device="cpu", progress=progress,
        )
        answer = replace(answer, local_rotations=refinement.local_rotations, bone_lengths=refinement.bone_lengths,
                         root_rotations=refinement.root_rotations, root_positions=refinement.root_positions,
                         contacts=refinement.contacts)
    if options.body_height is not None:
        answer = scaled_to_height(answer, options.body_height)
        refinement = None if refinement is None else scaled_to_height(refinement, options.body_height)
    return answer_to_motion(answer, tuple(view_names), fps, reference, options, refinement)


def reconstruct(
    clip: "KeypointClip",
    model: torch.nn.Module,
    options: RunOptions | None = None,
    device: torch.device | str = "cpu",
    progress: Callable[[int], None] | None = None,
) -> Reconstruction:
    """:func:`reconstruct_joints` on a loaded keypoint clip (``flex2anim.keypoints``)."""
    from flex2anim.keypoints import to_input_joints

    return reconstruct_joints(
        model,
        to_input_joints(clip),
        np.array([view.width for view in clip.views], dtype=np.float64),
        np.array([view.height for view in clip.views], dtype=np.float64),
        tuple(view.name for view in clip.views),
        clip.fps,
        options,
        device=device,
        progress=progress,
    )
