"""Self-calibrating multi-view refinement: the network's answer as the start, every view's 2D keypoints
as the evidence.

The network predicts a body shared by all views (local joint rotations, one symmetric set of bone
lengths) and, per view, the root as that camera sees it.  From these, this module builds a small
bundle adjustment in which the person is the calibration object:

* **Parameters**: the shared local joint rotations of every frame; the symmetric bone lengths (one
  set per clip; the calibration stage holds the measured bones' length-weighted mean: absolute
  scale is not observable without calibration, so the network's body size is kept); the world root
  trajectory (rotation, position); per view a camera (world-from-camera rotation and centre; one
  pose for a *static* view, one per frame for a *moving* view), a focal length in image units
  (fixed when given) and, where every view is static, a principal point.  Rotations are parametrised as
  axis-angle corrections ``R = R_0 exp([delta])`` of their initial values.
* **Objective** (a MAP estimate; every term is a squared error divided by its expected spread,
  but for the joints' accelerations, which have a Cauchy penalty so that a real swing is not
  smoothed away): confidence-weighted robust (Geman-McClure) reprojection error of all input joints
  in all views, perspective projection in image units; priors keeping the joint rotations, the
  per-view root rotations and the bone lengths near the network's; the focal lengths near their
  prior; joint and camera accelerations small; feet with a high contact probability not sliding
  (static rigs only; the contacts are first checked against the calibration stage's joints: a foot
  they show moving loses its contact, so a network that reads a swinging foot as planted does not pin
  it, and one they show resting on the floor gains the contact the network missed:
  :func:`flex2anim.contact_evidence.contacts_given_measurements`).
* **Stages**: the cameras are calibrated first with the body relaxed to free joints held together by
  rigid bones (Levenberg-Marquardt, :mod:`flex2anim.bundle`; a moving view has a pose per frame), from
  two starts — the network's relative cameras, and the essential matrices of the 2D alone
  (:mod:`flex2anim.epipolar`) — keeping the one that explains the 2D better (where views may move,
  with them moving, on a probe window); the joints are smoothed in time; ``auto`` views are let move
  where per-frame cameras explain them clearly better on the probe window; a static rig is refitted
  with its principal points; then the body (rotations, bones, root) is fitted through the calibrated
  cameras by Adam, and its joints are smoothed in time once more (the body fit's own 2D term lets
  the noise back in).
* **Robustness**: the robust scale is annealed from large to small (graduated non-convexity); a view
  whose residual stays far above the others' is flagged and down-weighted; the result is kept only if
  it explains the 2D better than the network's own answer and its body faces the cameras roughly as
  the network read them (a mirror-image fit explains the 2D as well), else the network's answer is returned.

World frame of the result: the reference view's camera frame as the network saw it at the start
(x right, y down, z forward, metres); :mod:`flex2anim.world` levels it afterwards.  The refined body
and the refined cameras come back as per-view root tracks, the network's output format, so the rest of
the pipeline is the same with or without refinement.

Modules, each importing only those before it: :mod:`~flex2anim.refine.body` (the body's points and
rotations), :mod:`~flex2anim.refine.options` (options, input, result), :mod:`~flex2anim.refine.problem`
(one window's tensors), :mod:`~flex2anim.refine.calibration` (the cameras from the person),
:mod:`~flex2anim.refine.body_fit`, :mod:`~flex2anim.refine.rig` (the automatic rig decision) and
:mod:`~flex2anim.refine.checks` (whether a result is kept); this one runs them (:func:`refine`).
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Callable, TypeVar

import numpy as np
import torch
from threadpoolctl import threadpool_limits

from flex2anim.arrays import tensor_to_numpy
from flex2anim.kinematics import rest_height
from flex2anim.rotations import nearest_rotation
from flex2anim.skeleton import Skeleton
from flex2anim.refine.body import body_points
from flex2anim.refine.options import NetworkAnswer, Refinement, RefineOptions
from flex2anim.refine.problem import (
    _initial_world, _medians_px, _network_points, _problem, _Problem, _rigid_fit, _slice_answer, _window_problem,
)
from flex2anim.refine.calibration import _calibrated, _calibration_cost, _epipolar_cameras, _point_residuals
from flex2anim.refine.body_fit import _fit_body, _raw_reprojection, _squared_from_tracks
from flex2anim.refine.rig import _moving_views, _probes
from flex2anim.refine.checks import (
    _bad_views, _facing_doubt, _network_misfit_mm, _network_result, _pair_doubt, _pose_change_mm, _root_deviation_deg,
)

__all__ = ["NetworkAnswer", "RefineOptions", "Refinement", "body_points", "refine", "scaled", "scaled_to_height"]

#: Principal points are estimated only with at least this many views: two views' 2D fix their
#: relative geometry only up to 7 numbers (a fundamental matrix), so an offset trades with a turn
#: (2 noisy views, seed 0: 72.1 -> 72.9 mm static, 69.6 -> 71.0 moving with them estimated).
MIN_PRINCIPAL_VIEWS = 3


def refine(
    answer: NetworkAnswer,
    keypoints: np.ndarray,
    pixel_scale: np.ndarray,
    fps: float,
    focal: np.ndarray,
    reference: int,
    options: RefineOptions | None = None,
    device: torch.device | str = "cpu",
    progress: Callable[[int], None] | None = None,
    cameras: tuple[np.ndarray, np.ndarray] | None = None,
) -> Refinement:
    """Refine the network's answer against every view's 2D keypoints.

    Args:
        answer: the network's answer (:class:`NetworkAnswer`), ``K`` views, ``T`` frames.
        keypoints: ``(K, T, N, 3)`` input joints in image units ``(u, v)`` and confidence
            (``skeleton.INPUT_JOINT_NAMES`` order; missing joints have confidence 0).
        pixel_scale: ``(K,)`` the long side of each image in pixels (to report errors in pixels).
        fps: frame rate.
        focal: ``(K,)`` initial focal lengths in image units (held fixed with ``options.focal_fixed``).
        reference: the view whose initial camera frame is the refinement's world.
        options: see :class:`RefineOptions`.
        device: where the optimisation runs.
        progress: called with the number of frames finished after each window.
        cameras: one more start for the static calibration beside the network's cameras and the
            2D's, e.g. a rough calibration: ``((K, 3, 3) world-from-camera rotations, (K, 3) centres
            in metres)`` in the reference camera's frame (x right, y down, z forward); like the
            others it is kept only where it explains the 2D best.

    The result (the network's answer too, where the fit is rejected or fails) is scaled to
    ``options.body_height`` (:func:`scaled_to_height`; ``None`` keeps the network's size).

    While it runs, numpy's and scipy's BLAS are held to one thread, process-wide (``threadpoolctl``).
    """
    # numpy's and scipy's BLAS run one thread here: their small solves gain nothing from more, and
    # their idle threads spinning beside torch's made the moving-camera solves ~3x slower on 2 cores.
    start = time.perf_counter()
    with threadpool_limits(limits=1, user_api="blas"):
        try:
            result = _refine(answer, keypoints, pixel_scale, fps, focal, reference, options, device, progress, cameras)
            failure = None if _finite(result) else "it came out with non-finite values"
        except (np.linalg.LinAlgError, torch.linalg.LinAlgError) as error:
            failure = f"a solve failed ({str(error).splitlines()[0]})"
    options = options or RefineOptions()
    if failure is not None:
        # A degenerate rig (views that see the same thing from the same place) or a numerical
        # breakdown: the network's answer, never a broken one.
        views = answer.root_rotations.shape[0]
        focal = np.broadcast_to(np.asarray(focal, dtype=np.float64), (views,)).copy()
        raw_px = _raw_reprojection(answer, *_observations(keypoints), pixel_scale, focal)
        rigs = tuple("moving" if r == "moving" else "static" for r in options.rigs_for(views))
        result = _network_result(answer, reference, focal, rigs, raw_px, (), time.perf_counter() - start,
                                 (f"refinement failed: {failure}; the network's answer is used",))
    return result if options.body_height is None else scaled_to_height(result, options.body_height)


_Scalable = TypeVar("_Scalable", NetworkAnswer, Refinement)


def scaled(answer: _Scalable, scale: float) -> _Scalable:
    """``answer`` with every length times ``scale``: bone lengths, root positions and (a refinement's)
    camera positions; rotations and focal lengths unchanged, so every view's 2D projection is too."""
    changes = {"bone_lengths": answer.bone_lengths * scale, "root_positions": answer.root_positions * scale}
    if isinstance(answer, Refinement):
        changes["camera_positions"] = answer.camera_positions * scale
    return replace(answer, **changes)


def scaled_to_height(answer: _Scalable, height: float) -> _Scalable:
    """``answer`` :func:`scaled` so that its skeleton's T-pose is ``height`` metres tall (toes to head top)."""
    return scaled(answer, height / rest_height(Skeleton.from_bone_lengths(answer.bone_lengths.astype(np.float64))))


def _observations(keypoints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``((K, T, N, 2) uv, (K, T, N) confidence in [0, 1])`` of ``(K, T, N, 3)`` keypoints, missing
    values as 0."""
    keypoints = np.asarray(keypoints, dtype=np.float64)
    return np.nan_to_num(keypoints[..., :2]), np.clip(np.nan_to_num(keypoints[..., 2]), 0.0, 1.0)


def _finite(result: Refinement) -> bool:
    """Whether every number of a refinement's answer and cameras is finite."""
    arrays = (result.local_rotations, result.bone_lengths, result.root_rotations, result.root_positions,
              result.camera_rotations, result.camera_positions, result.focal, result.principal, result.contacts)
    return all(bool(np.all(np.isfinite(a))) for a in arrays)


def _refine(
    answer: NetworkAnswer, keypoints: np.ndarray, pixel_scale: np.ndarray, fps: float, focal: np.ndarray,
    reference: int, options: RefineOptions | None, device: torch.device | str,
    progress: Callable[[int], None] | None, cameras: tuple[np.ndarray, np.ndarray] | None,
) -> Refinement:
    """:func:`refine`'s work."""
    options = options or RefineOptions()
    start = time.perf_counter()
    deadline = None if options.time_budget is None else start + options.time_budget
    device = torch.device(device)
    views, frames = answer.root_rotations.shape[:2]
    keypoints = np.asarray(keypoints, dtype=np.float64)
    if keypoints.shape[:2] != (views, frames):
        raise ValueError(f"keypoints must be ({views}, {frames}, N, 3), got {keypoints.shape}")
    if cameras is not None and (np.shape(cameras[0]) != (views, 3, 3) or np.shape(cameras[1]) != (views, 3)):
        raise ValueError(f"cameras must be (({views}, 3, 3) rotations, ({views}, 3) centres), got "
                         f"{np.shape(cameras[0])}, {np.shape(cameras[1])}")
    uv, confidence = _observations(keypoints)
    focal = np.broadcast_to(np.asarray(focal, dtype=np.float64), (views,)).copy()
    start_focal = focal.copy()
    network = answer  # what a rejected fit falls back to (``answer`` takes the calibrated bone lengths)
    requested = options.rigs_for(views)
    raw_px = _raw_reprojection(answer, uv, confidence, pixel_scale, focal)
    notes: tuple[str, ...] = ()

    # Initial cameras in the reference camera's frame: each view's network answer aligned with the
    # reference view's over the frames both trust (one rigid fit over all their joints), on the
    # frames the calibration will use.
    stride = max(1, -(-frames // options.calibration_frames))
    sub = slice(0, frames, stride)
    good = (answer.reliable & answer.reliable[reference][None])[:, sub]
    per_view = _network_points(_slice_answer(answer, sub))
    cam_rot = np.empty((views, frames, 3, 3))
    cam_pos = np.empty((views, frames, 3))
    for k in range(views):
        use = good[k] if good[k].sum() >= 1 else np.ones(good.shape[1], dtype=bool)
        weight = (confidence[k, sub] * confidence[reference, sub])[use]
        cam_rot[k], cam_pos[k] = _rigid_fit(per_view[k, use], per_view[reference, use], weight)
    view_weight = np.ones(views)
    flagged: list[int] = []
    moving = np.array([r == "moving" for r in requested])
    with torch.enable_grad():
        # Every view not declared moving is first calibrated as static, on frames spread over the clip.
        sub_answer = _slice_answer(answer, sub)
        weights = confidence[:, sub]
        root_rot0, root_pos0 = _initial_world(sub_answer, cam_rot[:, sub], cam_pos[:, sub], weights.mean(-1) * sub_answer.reliable)
        problem = _problem(uv[:, sub], weights, pixel_scale, sub_answer, root_rot0, root_pos0, cam_rot[:, :1],
                           cam_pos[:, :1], focal, np.zeros(views, dtype=bool), fps / stride, device)
        problem = _calibrated(problem, options, deadline)
        # Further starts, each kept when it explains the 2D better: from the 2D alone (essential
        # matrices; the network's relative cameras can be far off: a view it reads back to front, wide
        # baselines), and from the cameras the caller gave. The 2D's start is skipped where the
        # network's already explains every one of three or more views within the expected noise
        # (another basin could fit no better; two views leave a wrong basin room to fit them both,
        # and their essential matrix is their whole relative pose).
        explained = views >= 3 and bool(np.all(_medians_px(_point_residuals(problem), weights, pixel_scale)
                                               <= options.noise_px * np.asarray(pixel_scale)))
        starts = [("the 2D alone (epipolar geometry)",
                   None if explained else _epipolar_cameras(uv[:, sub], weights, focal, reference, answer.bone_lengths,
                                                            options.noise_px)),
                  ("the cameras given", cameras)]
        sub_frames = len(sub_answer.reliable[0])
        candidates: list[tuple[str | None, _Problem]] = [(None, problem)]
        for label, start_cameras in starts:
            if start_cameras is None:
                continue
            rot_s = np.broadcast_to(np.asarray(start_cameras[0], dtype=np.float64)[:, None], (views, sub_frames, 3, 3))
            pos_s = np.broadcast_to(np.asarray(start_cameras[1], dtype=np.float64)[:, None], (views, sub_frames, 3))
            root_rot_s, root_pos_s = _initial_world(sub_answer, rot_s, pos_s, weights.mean(-1) * sub_answer.reliable)
            candidates.append((label, _calibrated(_problem(uv[:, sub], weights, pixel_scale, sub_answer, root_rot_s,
                                                           root_pos_s, rot_s[:, :1], pos_s[:, :1], focal,
                                                           np.zeros(views, dtype=bool), fps / stride, device),
                                                  options, deadline)))
        # The static fit ranks the starts; where views may move, the fit with them moving decides (a
        # static calibration of a moving rig can fit best from a start whose cameras are far off).
        candidates.sort(key=lambda candidate: _calibration_cost(candidate[1], options))
        probes = _probes(answer, uv, confidence, pixel_scale, [c[1] for c in candidates], requested, fps, options,
                         deadline, device)

        def adopt(index: int) -> tuple[str | None, _Problem, np.ndarray, NetworkAnswer]:
            """Start ``index``'s static cameras into ``cam_rot``, ``cam_pos``: its label, calibration,
            focal lengths and answer (with its bone lengths)."""
            return _adopted(candidates[index][1], cam_rot, cam_pos, network, candidates[index][0])

        chosen, problem, focal, answer = adopt(0)
        decided, why, probed = np.zeros(views, dtype=bool), (), None
        # The start whose moving fit explains the probe best, unless the views all come out static
        # from it: then the static fit's ranking holds (the moving fit can prefer a worse static basin).
        for probe in probes[:1] + [p for p in probes[1:] if p.start == 0]:
            chosen, problem, focal, answer = adopt(probe.start)
            decided, why, probed = _moving_views(probe, answer, uv, confidence, pixel_scale, cam_rot, cam_pos, focal,
                                                 requested, fps, options, deadline, device)
            if (decided | moving).any():
                break
        if chosen is not None:
            notes += (f"cameras: the start from {chosen} fitted better than the network's",)
        moving |= decided
        principal = np.zeros((views, 2))
        if not moving.any() and options.principal_sigma > 0 and views >= MIN_PRINCIPAL_VIEWS:
            # A static rig: its calibration again with the principal points, and the observations
            # centred on them from here on.
            problem = _calibrated(problem, options, deadline, recalibrate=True, principal=True)
            principal = tensor_to_numpy(problem.principal).astype(np.float64)
            uv = uv - principal[:, None, None]
            chosen, problem, focal, answer = _adopted(problem, cam_rot, cam_pos, network, chosen)
        notes += why
        rigs = tuple("moving" if m else "static" for m in moving)
        fixed = not moving.any()
        windows = _windows(frames, options.chunk_frames, options.overlap_frames)
        out = {key: None for key in ("local", "root_rot_cam", "root_pos_cam", "cam_rot", "cam_pos", "contacts")}
        bones = answer.bone_lengths.astype(np.float64)
        for window in windows:
            part = slice(window[0], window[1])
            # A calibration already done for this window: the first one (static, every frame), or the
            # rig decision's (its probe covered the clip); only where the window is the whole clip.
            reuse = None if len(windows) > 1 else (problem if stride == 1 else None) if fixed else probed
            result = _solve_window(_slice_answer(answer, part), uv[:, part], confidence[:, part], pixel_scale,
                                   cam_rot[:, part], cam_pos[:, part], focal, moving, fps, options, deadline, device,
                                   view_weight, fixed=fixed, calibrated=reuse, free_bones=len(windows) == 1)
            if len(windows) == 1 and not flagged:
                squared = result["squared"]
                medians = _medians_px(squared, confidence, pixel_scale)
                bad = _bad_views(medians, options.bad_view_ratio, options.noise_px * np.asarray(pixel_scale))
                if bad:
                    flagged = bad
                    view_weight[bad] = 0.05
                    for k in bad:
                        notes += (f"view {k} fits much worse than the others (median {medians[k]:.0f} px): "
                                  "down-weighted (wrong person or not in sync?)",)
                    result = _solve_window(_slice_answer(answer, part), uv[:, part], confidence[:, part], pixel_scale,
                                           cam_rot[:, part], cam_pos[:, part], focal, moving, fps, options, deadline,
                                           device, view_weight, fixed=fixed, free_bones=len(windows) == 1)
            _blend(out, result, window, frames, views)
            if len(windows) == 1:
                focal, bones = result["focal"], result["bones"]
            if progress is not None:
                progress(window[3] - window[2])
    root_cam_rot = out["root_rot_cam"]
    dropped = (network.contacts >= 0.5) & (out["contacts"] < 0.5)
    gained = (network.contacts < 0.5) & (out["contacts"] >= 0.5)
    for foot, side in enumerate(("left", "right")):
        if dropped[:, foot].any():
            notes += (f"contacts: the views show the {side} foot moving or off the floor in {int(dropped[:, foot].sum())} "
                      "frames the network had it planted: not in contact there",)
        if gained[:, foot].any():
            notes += (f"contacts: the views show the {side} foot resting on the floor in {int(gained[:, foot].sum())} "
                      "frames the network had it lifted: in contact there",)
    root_cam_pos = out["root_pos_cam"]
    squared = _squared_from_tracks(out["local"], bones, root_cam_rot, root_cam_pos, focal, uv)
    refined_px = _medians_px(squared, confidence * view_weight[:, None, None], pixel_scale)
    usable = [k for k in range(views) if k not in flagged and np.isfinite(raw_px[k]) and np.isfinite(refined_px[k])]
    fits, doubt = False, None
    if usable:
        # Better than the network by a margin, or within the expected noise: a fit that gains little
        # in 2D while estimating every camera has more ways to be wrong than to be right.
        refined_med, raw_med = float(np.median(refined_px[usable])), float(np.median(raw_px[usable]))
        noise = options.noise_px * float(np.median(np.asarray(pixel_scale)[usable]))
        fits = refined_med <= raw_med and (refined_med <= options.accept_ratio * raw_med or refined_med <= noise)
        if fits and views == 2 and moving.any() and refined_med > options.two_view_moving_fit * noise:
            doubt = (f"two views with one moving fit only to {refined_med:.1f} px, not well within the expected noise "
                     f"({noise:.0f} px): a camera posed per frame fits such 2D from a wrong pair of cameras as well")
    turned = _root_deviation_deg(root_cam_rot, network.root_rotations, network.reliable)
    turned[flagged] = np.nan
    doubt = doubt or _facing_doubt(turned, focal, start_focal, refined_px, raw_px, options)
    changed = _pose_change_mm(out["local"], bones, network)
    allowed = max(options.max_pose_change_mm,
                  options.pose_change_gain * _network_misfit_mm(network, raw_px, start_focal, pixel_scale))
    if doubt is None and moving.any():
        doubt = _pair_doubt(root_cam_rot, network, moving, flagged, options)
    if doubt is None and not changed <= allowed:
        doubt = (f"its pose differs from the network's by {changed:.0f} mm on average (each frame aligned), more "
                 "than the network's own errors explain (a wrong solution?)")
    seconds = time.perf_counter() - start
    if not fits or doubt is not None:
        why = "it fits the 2D not clearly better than the network's answer" if not fits else doubt
        notes += (f"refinement rejected: {why}; the network's answer is used",)
        return _network_result(network, reference, start_focal, rigs, raw_px, tuple(flagged), seconds, notes)
    return Refinement(
        out["local"].astype(np.float32), bones.astype(np.float32), root_cam_rot, root_cam_pos, out["cam_rot"],
        out["cam_pos"], focal, principal, rigs, refined_px, raw_px, tuple(flagged), out["contacts"].astype(np.float32),
        True, seconds, notes,
    )


def _adopted(calibration: _Problem, cam_rot: np.ndarray, cam_pos: np.ndarray, network: NetworkAnswer,
             label: str | None) -> tuple[str | None, _Problem, np.ndarray, NetworkAnswer]:
    """A static calibration's cameras written into ``(K, T, ...)`` ``cam_rot``, ``cam_pos``; returns
    ``(label, calibration, its focal lengths, the network's answer with its bone lengths)``."""
    cam_rot[:] = tensor_to_numpy(calibration.cam_rot0)
    cam_pos[:] = tensor_to_numpy(calibration.cam_pos0)
    return label, calibration, tensor_to_numpy(calibration.focal0), replace(network, bone_lengths=tensor_to_numpy(calibration.bones0))


def _windows(frames: int, chunk: int, overlap: int) -> list[tuple[int, int, int, int]]:
    """``(start, end, core_start, core_end)`` windows of at most ``chunk`` frames overlapping by ``overlap``."""
    if frames <= chunk:
        return [(0, frames, 0, frames)]
    step = chunk - overlap
    starts = list(range(0, frames - chunk, step)) + [frames - chunk]
    out = []
    for i, s in enumerate(starts):
        core_start = s if i == 0 else starts[i - 1] + chunk
        out.append((s, s + chunk, min(core_start, s + chunk), s + chunk))
    return out


def _blend(out: dict, result: dict, window: tuple[int, int, int, int], frames: int, views: int) -> None:
    """Write a window's result into ``out``; in the overlap with the previous window, cross-fade
    linearly (rotations re-orthonormalised)."""
    start, end, _, _ = window
    if out["local"] is None:
        out["local"] = np.zeros((frames,) + result["local"].shape[1:], dtype=np.float32)
        out["root_rot_cam"] = np.zeros((views, frames, 3, 3), dtype=np.float32)
        out["root_pos_cam"] = np.zeros((views, frames, 3), dtype=np.float64)
        out["cam_rot"] = np.zeros((views, frames, 3, 3), dtype=np.float64)
        out["cam_pos"] = np.zeros((views, frames, 3), dtype=np.float64)
        out["contacts"] = np.zeros((frames, 2), dtype=np.float64)
        out["_filled"] = 0
    filled = out["_filled"]
    overlap = max(0, filled - start)
    fade = np.ones(end - start)
    if overlap:
        fade[:overlap] = (np.arange(overlap) + 1.0) / (overlap + 1.0)
    pairs = (("local", 0), ("root_rot_cam", 1), ("root_pos_cam", 1), ("cam_rot", 1), ("cam_pos", 1), ("contacts", 0))
    for key, axis in pairs:
        new = np.asarray(result[key], dtype=np.float64)
        if key in ("cam_rot", "cam_pos") and new.shape[1] == 1:
            new = np.repeat(new, end - start, axis=1)
        target = np.moveaxis(out[key], axis, 0)
        new = np.moveaxis(new, axis, 0)
        shape = (-1,) + (1,) * (new.ndim - 1)
        old = target[start:end].astype(np.float64)
        mixed = np.where((np.arange(end - start) < overlap).reshape(shape), old * (1 - fade.reshape(shape)) + new * fade.reshape(shape), new)
        if key in ("local", "root_rot_cam", "cam_rot") and overlap:
            mixed[:overlap] = nearest_rotation(mixed[:overlap])
        target[start:end] = mixed
    out["_filled"] = end


def _solve_window(
    answer: NetworkAnswer, uv: np.ndarray, confidence: np.ndarray, pixel_scale: np.ndarray, cam_rot: np.ndarray,
    cam_pos: np.ndarray, focal: np.ndarray, moving: np.ndarray, fps: float, options: RefineOptions,
    deadline: float | None, device: torch.device, view_weight: np.ndarray, fixed: bool = False,
    calibrated: _Problem | None = None, free_bones: bool = True,
) -> dict[str, np.ndarray]:
    """Optimise one window; ``fixed``: static cameras, focal lengths and bones held (estimated before);
    ``calibrated``: the window's problem as the calibration stage left it (skips that stage)."""
    if calibrated is not None:
        return _fit_body(calibrated, options, deadline, moving, free_bones)
    problem = _window_problem(answer, uv, confidence, pixel_scale, cam_rot, cam_pos, focal, moving, fps, device, view_weight)
    problem = _calibrated(problem, options, deadline, free_cameras=not fixed, recalibrate=True)
    return _fit_body(problem, options, deadline, moving, free_bones)
