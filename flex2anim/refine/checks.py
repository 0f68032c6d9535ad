"""Whether a refined result is kept: its checks against the network's answer (the facing, the
relative rotations of moving views, the change of pose) and against the other views.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from flex2anim.rotations import procrustes_align, rotation_angle_deg
from flex2anim.skeleton import INPUT_INDICES
from flex2anim.refine.body import body_points
from flex2anim.refine.options import NetworkAnswer, Refinement, RefineOptions
from flex2anim.refine.problem import implied_cameras, _slice_answer
from flex2anim.refine.calibration import _moving_pairs, _relative_rotations


def _network_result(network: NetworkAnswer, reference: int, focal: np.ndarray, rigs: tuple[str, ...], raw_px: np.ndarray,
                    flagged: tuple[int, ...], seconds: float, notes: tuple[str, ...]) -> Refinement:
    """The network's own answer as a :class:`Refinement` (``refined`` False), its cameras implied by
    the per-view root tracks."""
    rot_t, pos_t = implied_cameras(network, reference)
    views = len(focal)
    return Refinement(network.local_rotations, network.bone_lengths, network.root_rotations, network.root_positions, rot_t,
                      pos_t, focal, np.zeros((views, 2)), rigs, raw_px, raw_px, flagged, network.contacts, False, seconds,
                      notes)


def _root_deviation_deg(refined: np.ndarray, network: np.ndarray, reliable: np.ndarray) -> np.ndarray:
    """``(K,)`` per view, the median over reliable frames of the angle between ``(K, T, 3, 3)``
    refined and network root rotations in that camera, degrees (NaN where no frame is reliable)."""
    angle = rotation_angle_deg(refined.astype(np.float64), network.astype(np.float64))
    return np.array([np.median(angle[k][reliable[k]]) if reliable[k].any() else np.nan for k in range(len(angle))])


def _network_misfit_mm(network: NetworkAnswer, raw_px: np.ndarray, focal: np.ndarray, pixel_scale: np.ndarray) -> float:
    """The network's median 2D misfit (``(K,)`` pixels, each view through its own root) as a distance
    at the body, millimetres: pixels times the root's depth over the focal length in pixels, median
    over views (NaN views left out; 0 when none is left)."""
    depth = np.median(network.root_positions[..., 2], axis=1)
    metres = raw_px * depth / (np.asarray(focal, dtype=np.float64) * np.asarray(pixel_scale, dtype=np.float64))
    metres = metres[np.isfinite(metres) & (depth > 0)]
    return 1000.0 * float(np.median(metres)) if metres.size else 0.0


#: :func:`_pose_change_mm` compares at most this many frames.
POSE_CHANGE_FRAMES = 2000


def _pose_change_mm(local_rotations: np.ndarray, bone_lengths: np.ndarray, network: NetworkAnswer) -> float:
    """Mean over frames and input joints of the distance between a body (``(T, J, 3, 3)`` local
    rotations, bone lengths in metres) and the network's, each frame aligned by a rotation, a
    translation and a scale (Umeyama), millimetres; over at most :data:`POSE_CHANGE_FRAMES` frames
    spread over the clip (bounded memory on long clips)."""
    stride = max(1, -(-len(local_rotations) // POSE_CHANGE_FRAMES))
    local_rotations = local_rotations[::stride]
    network = _slice_answer(network, slice(0, None, stride))
    with torch.no_grad():
        def joints(local: np.ndarray, bones: np.ndarray) -> torch.Tensor:
            body = body_points(torch.as_tensor(local, dtype=torch.float64), torch.as_tensor(bones, dtype=torch.float64))
            return body[:, list(INPUT_INDICES)]

        body, reference = joints(local_rotations, bone_lengths).numpy(), joints(network.local_rotations, network.bone_lengths).numpy()
    return 1000.0 * float(np.linalg.norm(procrustes_align(body, reference) - reference, axis=-1).mean())


#: A view may face the cameras further than ``max_root_deviation_deg`` from the network's reading
#: only with its focal length within this many ``focal_prior_sigma`` of the start.
FACING_FOCAL_SIGMAS = 2.0

#: ... and more than this many degrees only where the fit explains its 2D clearly better than the
#: network's answer did (``accept_ratio``).
FACING_TURN_UNEXPLAINED_DEG = 90.0


def _facing_doubt(turned: np.ndarray, focal: np.ndarray, start_focal: np.ndarray, refined_px: np.ndarray,
                  raw_px: np.ndarray, options: RefineOptions) -> str | None:
    """Why a refined body's facing contradicts the network's reading of the views, or ``None``.

    A mirror-image or depth-reversed fit is turned away from that reading in every view: the median
    over views of ``turned`` (``(K,)`` degrees, :func:`_root_deviation_deg`; NaN: not judged) must be
    within ``options.max_root_deviation_deg`` (``two_view_root_deviation_deg`` with two views). One
    view may be turned further (the network misreads a hard view by 50-75 degrees where the views
    agree on the right fit), but not through a focal length (``(K,)`` image units) more than
    :data:`FACING_FOCAL_SIGMAS` prior spreads from its start: a view refitted as seen from far away
    (or close up) trades its perspective for depth, the way a wrong basin explains it. Nor by more
    than :data:`FACING_TURN_UNEXPLAINED_DEG` where its median reprojection error (``refined_px``,
    pixels) is not clearly below the network's own (``raw_px``):
    a network that read the view back to front misfits its 2D badly; one whose reading the 2D fits
    about as well was right, and the refined camera of that view is a wrong solution (seen on a
    synthetic moving rig: one view turned over 100 degrees, fitted no better than by the network).
    """
    limit = options.two_view_root_deviation_deg if len(turned) == 2 else options.max_root_deviation_deg
    judged = np.flatnonzero(np.isfinite(turned))
    if judged.size == 0:
        return "no frame of the network's answer is reliable enough to check it against"
    middle = float(np.median(turned[judged]))
    if middle > limit:
        return (f"its body faces the cameras {middle:.0f} degrees away from the network's reading of the views "
                "(a mirror-image or depth-reversed solution?)")
    for k in judged:
        shift = abs(float(np.log(focal[k] / start_focal[k]))) / options.focal_prior_sigma
        if turned[k] > limit and shift > FACING_FOCAL_SIGMAS:
            return (f"its body faces view {k} {turned[k]:.0f} degrees away from the network's reading of it, through "
                    f"a focal length of {focal[k]:.2f} against {start_focal[k]:.2f} at the start (a wrong solution?)")
        if turned[k] > FACING_TURN_UNEXPLAINED_DEG and not refined_px[k] <= options.accept_ratio * raw_px[k]:
            return (f"its body faces view {k} {turned[k]:.0f} degrees away from the network's reading of it, though "
                    f"that reading fits the view about as well ({raw_px[k]:.0f} px against {refined_px[k]:.0f}; a wrong "
                    "solution?)")
    return None


def _pair_doubt(root_rotations: np.ndarray, network: NetworkAnswer, moving: np.ndarray, flagged: Sequence[int],
                options: RefineOptions) -> str | None:
    """Why refined cameras, some moving, contradict the network's reading of the views, or ``None``:
    a pair of views (one moving, neither flagged) whose relative rotation (``Q_a Q_b^T`` of the
    ``(K, T, 3, 3)`` roots in the cameras) is more than ``options.max_pair_deviation_deg`` from the
    network's, median over the frames both read reliably, but no more than
    :data:`FACING_TURN_UNEXPLAINED_DEG` (the network's errors are 10-30 degrees, or a view read back to
    front, which :func:`_facing_doubt` judges)."""
    pairs = _moving_pairs(moving, flagged)
    if not pairs:
        return None
    index = torch.as_tensor(pairs)
    refined = _relative_rotations(torch.as_tensor(root_rotations, dtype=torch.float64), index).numpy()
    read = _relative_rotations(torch.as_tensor(network.root_rotations, dtype=torch.float64), index).numpy()
    angles = rotation_angle_deg(refined, read)  # (P, T)
    both = network.reliable[index[:, 0]] & network.reliable[index[:, 1]]
    medians = np.array([np.median(angle[use]) if use.any() else 0.0 for angle, use in zip(angles, both)])
    medians[medians > FACING_TURN_UNEXPLAINED_DEG] = 0.0
    worst = int(np.argmax(medians))
    if medians[worst] <= options.max_pair_deviation_deg:
        return None
    which = pairs[worst]
    return (f"view {which[1]}'s camera is turned {medians[worst]:.0f} degrees from where the network's reading puts it relative to view "
            f"{which[0]}'s (a camera posed per frame in a wrong solution?)")


def _bad_views(medians: np.ndarray, ratio: float, floor: np.ndarray) -> list[int]:
    """Views whose median residual is ``ratio`` times the median of the other views' (3+ views) and
    above ``ratio`` times the expected noise ``floor`` (``(K,)`` pixels)."""
    finite = np.flatnonzero(np.isfinite(medians))
    if len(finite) < 3:
        return []
    bad = []
    for k in finite:
        others = np.median(medians[[j for j in finite if j != k]])
        if medians[k] > ratio * max(others, floor[k]):
            bad.append(int(k))
    return bad if len(bad) < len(finite) - 1 else []
