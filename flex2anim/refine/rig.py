"""The automatic rig decision: which views move, from fits of a probe window with the views moving
and static (forward selection).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np
import torch

from flex2anim.arrays import tensor_to_numpy
from flex2anim.camera import world_to_camera
from flex2anim.rotations import rotation_angle_deg
from flex2anim.refine.options import NetworkAnswer, RefineOptions
from flex2anim.refine.problem import _medians_px, _Problem, _slice_answer, _window_problem
from flex2anim.refine.calibration import _calibrated, _calibration_cost, _point_residuals


#: ``auto``: frames of the probe window on which each view is calibrated both static and moving.
PROBE_FRAMES = 120

#: ``auto``: a view moves when cameras posed per frame fit it at least this much better than a static
#: one (median reprojection error); a static view of a static rig gains 0-7 % from the extra freedom,
#: a moving one 20-70 %.
AUTO_GAIN = 1.2

#: The same once another view of the rig moves: a moving rig's slowly moving views gain 5-10 %, and a
#: camera held static when it turns a little biases every frame's body as it sees it.
AUTO_GAIN_MOVING_RIG = 1.05


@dataclass(frozen=True)
class _Probe:
    """The probe window's fit with every ``auto`` (and declared moving) view moving.

    Attributes:
        window: the probe's frames.
        start: index of the static calibration it started from.
        fit: its calibration.
        medians: ``(K,)`` its median reprojection errors, pixels.
    """

    window: slice
    start: int
    fit: _Problem
    medians: np.ndarray


def _probes(answer: NetworkAnswer, uv: np.ndarray, confidence: np.ndarray, pixel_scale: np.ndarray,
            statics: Sequence[_Problem], rigs: Sequence[str], fps: float, options: RefineOptions,
            deadline: float | None, device: torch.device) -> list[_Probe]:
    """The middle :data:`PROBE_FRAMES` frames calibrated with the views that may move moving, from
    each static calibration of ``statics`` (cameras, focal and bone lengths; one that found the same
    cameras as an earlier one, up to the world frame, is skipped), best fit first
    (:func:`_calibration_cost`). Empty when no view may move or the clip is too short."""
    views, frames = uv.shape[:2]
    may_move = np.array([r != "static" for r in rigs])
    if not may_move.any() or frames < 3:
        return []
    begin = max(0, (frames - PROBE_FRAMES) // 2)
    window = slice(begin, begin + PROBE_FRAMES)
    found = []
    cameras = [_static_cameras(static) for static in statics]
    for index, static in enumerate(statics):
        if any(_same_cameras(cameras[index], cameras[earlier]) for earlier in range(index)):
            continue  # the same basin as a start already probed
        start = replace(answer, bone_lengths=tensor_to_numpy(static.bones0))
        fit = _calibrated(_window_problem(
            _slice_answer(start, window), uv[:, window], confidence[:, window], pixel_scale,
            _static_track(static.cam_rot0, frames)[:, window], _static_track(static.cam_pos0, frames)[:, window],
            tensor_to_numpy(static.focal0), may_move, fps, device, np.ones(views)),
            options, deadline, recalibrate=True)
        found.append(_Probe(window, index, fit, _medians_px(_point_residuals(fit), confidence[:, window], pixel_scale)))
    return sorted(found, key=lambda probe: _calibration_cost(probe.fit, options))


def _same_cameras(a: tuple[np.ndarray, np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray, np.ndarray],
                  degrees: float = 1.0, focal_ratio: float = 1.02, distance_ratio: float = 0.02) -> bool:
    """Whether two static calibrations ``(rotations (K, 3, 3) world-from-camera, centres (K, 3), focal
    lengths (K,))`` found the same cameras up to the choice of world frame (the gauge: one rigid motion
    of everything changes no reprojection): every view's rotation relative to view 0 within
    ``degrees``, its centre in view 0's frame within ``distance_ratio`` of the rig's size and its focal
    length within ``focal_ratio``."""
    def relative(rot: np.ndarray, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.swapaxes(rot[:1], -1, -2) @ rot, world_to_camera(pos, rot[0], pos[0])

    (rot_a, pos_a), (rot_b, pos_b) = relative(*a[:2]), relative(*b[:2])
    size = max(float(np.linalg.norm(pos_a, axis=-1).max()), 1e-6)
    return bool(np.all(rotation_angle_deg(rot_a, rot_b) <= degrees)
                and np.all(np.linalg.norm(pos_a - pos_b, axis=-1) <= distance_ratio * size)
                and np.all(np.abs(np.log(a[2] / b[2])) <= np.log(focal_ratio)))


def _static_cameras(problem: _Problem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A static calibration's ``(rotations (K, 3, 3), centres (K, 3), focal lengths (K,))`` float64."""
    return tensor_to_numpy(problem.cam_rot0[:, 0]), tensor_to_numpy(problem.cam_pos0[:, 0]), tensor_to_numpy(problem.focal0)


def _static_track(values: torch.Tensor, frames: int) -> np.ndarray:
    """``(K, 1, ...)`` static camera values as ``(K, frames, ...)`` float64."""
    array = tensor_to_numpy(values)
    return np.broadcast_to(array, (array.shape[0], frames) + array.shape[2:]).copy()


def _moving_views(probe: _Probe, answer: NetworkAnswer, uv: np.ndarray, confidence: np.ndarray,
                  pixel_scale: np.ndarray, cam_rot: np.ndarray, cam_pos: np.ndarray, focal: np.ndarray,
                  rigs: Sequence[str], fps: float, options: RefineOptions, deadline: float | None,
                  device: torch.device) -> tuple[np.ndarray, tuple[str, ...], _Problem | None]:
    """Decide the ``auto`` views by forward selection on the probe window.

    The probe window is calibrated with every auto view moving (``probe``), and with the views found
    so far moving and the rest static (from the static calibration ``cam_rot``, ``cam_pos``,
    ``focal``). The view whose static median reprojection error most exceeds its moving one is let
    move, if by more than :data:`AUTO_GAIN` times (:data:`AUTO_GAIN_MOVING_RIG` once a view moves)
    and a quarter of the expected noise (below that both fit about exactly), and the static fit is
    repeated without it: one moving view's misfit spreads over the others' in a joint fit.

    Returns:
        ``((K,) bool moving, one note per auto view, the probe's calibration with the views decided
        moving where the probe is the whole clip, else None)``.
    """
    views, frames = uv.shape[:2]
    auto = np.array([r == "auto" for r in rigs])
    declared = np.array([r == "moving" for r in rigs])
    part = probe.window
    fits: dict[tuple[bool, ...], _Problem] = {tuple(declared | auto): probe.fit}

    def medians(moving: np.ndarray) -> np.ndarray:
        problem = _window_problem(_slice_answer(answer, part), uv[:, part], confidence[:, part], pixel_scale,
                                  cam_rot[:, part], cam_pos[:, part], focal, moving, fps, device, np.ones(views))
        problem = fits[tuple(moving)] = _calibrated(problem, options, deadline, recalibrate=True)
        return _medians_px(_point_residuals(problem), confidence[:, part], pixel_scale)

    moving_px = probe.medians
    floor = 0.25 * options.noise_px * np.asarray(pixel_scale, dtype=np.float64)
    moving = declared.copy()
    static_px = medians(moving) if auto.any() else moving_px
    reported = static_px.copy()  # each view's static fit when it was decided
    while auto.any():
        gain = np.where(auto & ~moving & (static_px > floor), static_px / moving_px, 0.0)
        best = int(np.argmax(gain))
        if gain[best] <= (AUTO_GAIN_MOVING_RIG if moving.any() else AUTO_GAIN):
            break
        moving[best] = True
        reported[best] = static_px[best]
        if (auto & ~moving).any():
            static_px = medians(moving)
            reported[~moving] = static_px[~moving]
    decided = moving & auto
    notes = tuple(f"view {k}: {'moving' if decided[k] else 'static'} (a static camera fits it to {reported[k]:.1f} px, "
                  f"one posed per frame to {moving_px[k]:.1f} px)" for k in np.flatnonzero(auto))
    return decided, notes, fits[tuple(moving)] if frames <= PROBE_FRAMES else None
