"""One optimisation window's tensors (:class:`_Problem`), how they are built from the network's answer,
and the small rigid fits that start the cameras.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from flex2anim.camera import root_tracks_to_cameras
from flex2anim.rotations import nearest_rotation
from flex2anim.skeleton import INPUT_INDICES
from flex2anim.refine.body import body_points, chordal_mean, root_frame_rotations
from flex2anim.refine.options import NetworkAnswer


def implied_cameras(answer: NetworkAnswer, reference: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame camera poses in the reference camera's frame implied by the per-view root tracks:
    ``((K, T, 3, 3) world-from-camera, (K, T, 3) centres)``."""
    ref_rot = answer.root_rotations[reference][None].astype(np.float64)
    ref_pos = answer.root_positions[reference][None].astype(np.float64)
    return root_tracks_to_cameras(ref_rot, ref_pos, answer.root_rotations.astype(np.float64), answer.root_positions.astype(np.float64))


@dataclass
class _Problem:
    """Tensors of one optimisation window (float32 on ``device``)."""

    uv: torch.Tensor  # (K, T, N, 2) observations, image units
    weight: torch.Tensor  # (K, T, N) confidences x view weights
    pixel_scale: torch.Tensor  # (K,) long side in pixels
    local0: torch.Tensor  # (T, J, 3, 3)
    global0: torch.Tensor  # (T, J, 3, 3) the same as rotations in the root frame
    bones0: torch.Tensor  # (NUM_BONES,)
    root_rot0: torch.Tensor  # (T, 3, 3) world root
    root_pos0: torch.Tensor  # (T, 3)
    cam_rot0: torch.Tensor  # (K, T or 1, 3, 3)
    cam_pos0: torch.Tensor  # (K, T or 1, 3)
    net_root_cam: torch.Tensor  # (K, T, 3, 3) the network's root rotation in each camera
    net_reliable: torch.Tensor  # (K, T) float
    contacts: torch.Tensor  # (T, 2)
    moving: torch.Tensor  # (K,) bool
    focal0: torch.Tensor  # (K,)
    fps: float
    points: torch.Tensor | None = None  # (T, N, 3) input joints from the calibration stage, world
    point_tie: torch.Tensor | None = None  # (T, N, 3, 3) the body fit's pull towards them, metres^-2
    precision: torch.Tensor | None = None  # (K,) data weight of each view in the body fit (1: the expected noise)
    principal: torch.Tensor | None = None  # (K, 2) principal points ``uv`` was re-centred on, image units


def _medians_px(squared: np.ndarray, confidence: np.ndarray, pixel_scale: np.ndarray) -> np.ndarray:
    """``(K,)`` median reprojection error of the observed joints, pixels."""
    out = np.full(len(squared), np.nan)
    for k in range(len(squared)):
        seen = confidence[k] > 0
        if seen.any():
            out[k] = float(np.median(np.sqrt(squared[k][seen]))) * pixel_scale[k]
    return out


def _to_tensor(x: np.ndarray, device: torch.device) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x, dtype=np.float32), device=device)


def _problem(
    uv: np.ndarray, confidence: np.ndarray, pixel_scale: np.ndarray, answer: NetworkAnswer,
    root_rot0: np.ndarray, root_pos0: np.ndarray, cam_rot0: np.ndarray, cam_pos0: np.ndarray,
    focal0: np.ndarray, moving: np.ndarray, fps: float, device: torch.device,
) -> _Problem:
    t = lambda x: _to_tensor(x, device)  # noqa: E731
    return _Problem(
        uv=t(uv), weight=t(confidence), pixel_scale=t(pixel_scale), local0=t(answer.local_rotations),
        global0=t(root_frame_rotations(answer.local_rotations)),
        bones0=t(answer.bone_lengths), root_rot0=t(root_rot0), root_pos0=t(root_pos0), cam_rot0=t(cam_rot0),
        cam_pos0=t(cam_pos0), net_root_cam=t(answer.root_rotations), net_reliable=t(answer.reliable),
        contacts=t(answer.contacts), moving=torch.as_tensor(moving, device=device), focal0=t(focal0), fps=float(fps),
    )


def _slice_answer(answer: NetworkAnswer, frames: slice) -> NetworkAnswer:
    return NetworkAnswer(
        answer.local_rotations[frames], answer.bone_lengths, answer.root_rotations[:, frames],
        answer.root_positions[:, frames], answer.contacts[frames], answer.reliable[:, frames],
    )


def _initial_world(answer: NetworkAnswer, cam_rot: np.ndarray, cam_pos: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World root per frame averaged over the views through their initial cameras: ``((T, 3, 3), (T, 3))``."""
    rot = cam_rot @ answer.root_rotations.astype(np.float64)  # (K, T, 3, 3)
    pos = (cam_rot @ answer.root_positions.astype(np.float64)[..., None])[..., 0] + cam_pos
    w = weights + 1e-6
    return chordal_mean(rot, w, axis=0), (pos * w[..., None]).sum(0) / w.sum(0)[:, None]


def _network_points(answer: NetworkAnswer) -> np.ndarray:
    """``(K, T, N, 3)`` the input joints as each view's network answer places them in that camera."""
    with torch.no_grad():
        body = body_points(torch.as_tensor(answer.local_rotations, dtype=torch.float64),
                           torch.as_tensor(answer.bone_lengths, dtype=torch.float64)).numpy()[:, list(INPUT_INDICES)]
    return np.einsum("ktij,tnj->ktni", answer.root_rotations.astype(np.float64), body) + answer.root_positions[:, :, None]


def _rigid_fit(source: np.ndarray, target: np.ndarray, weight: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rotation ``R`` and translation ``t`` minimising ``sum w |target - (R source + t)|^2`` over
    ``(..., 3)`` point sets with ``(...)`` weights (Kabsch)."""
    x, y, w = source.reshape(-1, 3), target.reshape(-1, 3), weight.reshape(-1) + 1e-9
    mx, my = (w[:, None] * x).sum(0) / w.sum(), (w[:, None] * y).sum(0) / w.sum()
    rotation = nearest_rotation(((y - my) * w[:, None]).T @ (x - mx))
    return rotation, my - rotation @ mx


def _window_problem(answer: NetworkAnswer, uv: np.ndarray, confidence: np.ndarray, pixel_scale: np.ndarray,
                    cam_rot: np.ndarray, cam_pos: np.ndarray, focal: np.ndarray, moving: np.ndarray, fps: float,
                    device: torch.device, view_weight: np.ndarray) -> _Problem:
    """One window's problem through ``(K, T, ...)`` cameras (one pose per static view; a frame axis
    of 1 when no view moves), the world root where the views' network roots put it on average."""
    frames = uv.shape[1]
    if not moving.any():
        cam_rot0, cam_pos0 = cam_rot[:, :1], cam_pos[:, :1]
    else:
        cam_rot0, cam_pos0 = cam_rot.copy(), cam_pos.copy()
    weights = confidence * view_weight[:, None, None]
    root_rot0, root_pos0 = _initial_world(answer, np.broadcast_to(cam_rot0, (len(moving), frames, 3, 3)),
                                          np.broadcast_to(cam_pos0, (len(moving), frames, 3)),
                                          weights.mean(-1) * answer.reliable)
    return _problem(uv, weights, pixel_scale, answer, root_rot0, root_pos0, cam_rot0, cam_pos0, focal, moving, fps, device)
