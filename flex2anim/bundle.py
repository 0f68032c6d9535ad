"""Bundle adjustment with the person as the calibration object, solved by Levenberg-Marquardt.

The unknowns are free 3D points per frame (a person's joints), one pinhole camera per view
(world-from-camera rotation and centre: one pose for the clip if the view is *static*, one per frame
if it is *moving*; a focal length in image units and optionally a principal point for the clip) and
the lengths of a few rigid bones shared by all frames (each a pair of points one bone apart).  The
objective, a sum of squared normalised errors:

* confidence-weighted Geman-McClure reprojection error of every point in every view (image units,
  perspective projection :func:`flex2anim.camera.project`), the robust scale annealed from large to
  small over the solve (graduated non-convexity);
* the rigid bones: each pair's distance near its bone's length in every frame;
* priors: the points near a given body (weak: it fixes the gauge), the bone lengths' log ratios to
  their start (their mean weighted by the pairs' lengths, :func:`size_weights`, is fixed: absolute
  scale is not observable, and a short bone cannot shrink to let the long ones grow), the focal
  lengths' log ratios to their start, the principal points' offsets from the image centre (where
  they are estimated: a camera's image is seldom centred on its axis to better than about 1 % of
  its long side, and an offset the fit cannot take turns the camera instead), and for a moving view
  small accelerations of its rotation (the change of ``log(R_t^T R_{t+1})`` from frame to frame: a
  steady pan costs nothing) and centre.  (A zooming camera is fitted as one moving closer: the
  root-relative body it sees is the same.)

No residual couples two frames' points, so the normal equations have one dense ``3N x 3N`` block
per frame; the points are eliminated with the Schur complement (Triggs et al., "Bundle adjustment,
a modern synthesis", 2000).  What is left couples the static cameras and the bones with everything,
and a moving view's frame with its neighbours two frames either side: a small dense system when no
view moves, else a banded one with a dense border (banded Cholesky, then the border's Schur
complement).  Rotations are updated multiplicatively, ``R <- R exp([delta]_x)``.

Everything is float64 torch; shapes: ``K`` views, ``T`` frames, ``N`` points, ``B`` rigid bones.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
import torch
from scipy import linalg, sparse
from scipy.sparse import linalg as sparse_linalg

from flex2anim.arrays import tensor_to_numpy
from flex2anim.camera import MIN_DEPTH, project, world_to_camera
from flex2anim.rotations import rotvec_to_inverse_right_jacobian, rotvec_to_matrix, small_matrix_to_rotvec

#: Parameters of one camera in the solve: rotation correction (3), centre correction (3), log focal (1),
#: principal point (2).
CAMERA_PARAMETERS = 9
#: The first of them, a moving view's per frame: rotation and centre.
POSE_PARAMETERS = 6
#: Where the log focal and the principal point sit among a camera's parameters.
_FOCAL = POSE_PARAMETERS
_PRINCIPAL = (POSE_PARAMETERS + 1, POSE_PARAMETERS + 2)
#: A robust stage ends early once a step lowers its cost by less than this share (converged).
STAGE_TOLERANCE = 3e-4
#: Stiffness of the constraint keeping the body's size (:func:`size_weights`).
_MEAN_RIDGE = 1e6


@dataclass(frozen=True)
class BundleProblem:
    """Data and start of one bundle adjustment (float64 tensors on one device).

    Attributes:
        uv: ``(K, T, N, 2)`` observations, image units.
        weight: ``(K, T, N)`` confidences (0: missing).
        points: ``(T, N, 3)`` points, world, metres.
        prior_points: ``(T, N, 3)`` where the point prior pulls (the network's body), metres.
        cam_rot: ``(K, T, 3, 3)`` world-from-camera rotations (the same in every frame of a static view).
        cam_pos: ``(K, T, 3)`` camera centres, metres.
        focal: ``(K,)`` focal lengths, image units.
        lengths: ``(B,)`` rigid bone lengths, metres.
        prior_lengths: ``(B,)`` where the bone prior pulls, metres.
        prior_focal: ``(K,)`` where the focal prior pulls, image units.
        pairs: ``(P, 3)`` long: child point, parent point, bone (index into ``lengths``).
        moving: ``(K,)`` bool: the views with a camera per frame.
        rate: frames per second (the moving cameras' accelerations).
        principal: ``(K, 2)`` principal points, image units (offsets from the image centre), estimated
            (near 0, :attr:`BundleSettings.principal_sigma`); ``None``: at the centre, held there.
        view_pairs: ``(P, 2)`` long: pairs of views ``(a, b)`` whose relative rotation is pulled
            towards ``pair_rotations`` (:attr:`BundleSettings.pair_rotation_sigma`), or ``None``.
        pair_rotations: ``(P, T, 3, 3)`` where each pair's ``R_a^T R_b`` (camera ``b`` in camera ``a``'s
            frame) is pulled in each frame.
        pair_weight: ``(P, T)`` each frame's weight of that pull (0: none).
    """

    uv: torch.Tensor
    weight: torch.Tensor
    points: torch.Tensor
    prior_points: torch.Tensor
    cam_rot: torch.Tensor
    cam_pos: torch.Tensor
    focal: torch.Tensor
    lengths: torch.Tensor
    prior_lengths: torch.Tensor
    prior_focal: torch.Tensor
    pairs: torch.Tensor
    moving: torch.Tensor
    rate: float = 30.0
    principal: torch.Tensor | None = None
    view_pairs: torch.Tensor | None = None
    pair_rotations: torch.Tensor | None = None
    pair_weight: torch.Tensor | None = None

    def __post_init__(self) -> None:
        views, frames = self.uv.shape[:2]
        if self.cam_rot.shape != (views, frames, 3, 3) or self.cam_pos.shape != (views, frames, 3) or \
                self.focal.shape != (views,):
            raise ValueError(f"camera poses must be per view and frame, ({views}, {frames}, ...), focal lengths per view: got rotations "
                             f"{tuple(self.cam_rot.shape)}, centres {tuple(self.cam_pos.shape)}, focal {tuple(self.focal.shape)}")
        if self.moving.shape != (views,):
            raise ValueError(f"moving must be ({views},), got {tuple(self.moving.shape)}")
        if self.principal is not None and self.principal.shape != (views, 2):
            raise ValueError(f"principal points must be ({views}, 2), got {tuple(self.principal.shape)}")


@dataclass(frozen=True)
class BundleSettings:
    """Spreads (the objective's normalisation) and the solver's schedule.

    Attributes:
        noise: 2D detection noise, image units.
        robust_start, robust_end: Geman-McClure scale at the first and the last stage, image units.
        rigid_sigma: spread of a rigid pair's distance around its bone length, metres.
        point_sigma: spread of the points around ``prior_points``, metres.
        bone_sigma: spread of the bone lengths around ``prior_lengths``, log units.
        focal_sigma: spread of the focal lengths around ``prior_focal``, log units.
        principal_sigma: spread of the principal points around the image centre, image units.
        camera_acceleration_sigma: a moving camera's centre acceleration spread, metres / s^2, and
            its rotation's, radians / s^2.
        pair_rotation_sigma: spread of a view pair's relative rotation around
            :attr:`BundleProblem.pair_rotations` in each frame of weight 1, radians.
        free_cameras: the cameras, focal lengths and bones move (else only the points: a triangulation).
        free_focal: the focal lengths move (with ``free_cameras``).
        stages: robust scales, geometric from ``robust_start`` to ``robust_end``.
        iterations: Levenberg-Marquardt steps per stage at most (:data:`STAGE_TOLERANCE`).
    """

    noise: float
    robust_start: float
    robust_end: float
    rigid_sigma: float
    point_sigma: float
    bone_sigma: float
    focal_sigma: float
    principal_sigma: float = 0.01
    camera_acceleration_sigma: float = 6.0
    pair_rotation_sigma: float = 1.0
    free_cameras: bool = True
    free_focal: bool = True
    stages: int = 8
    iterations: int = 4

    def __post_init__(self) -> None:
        if min(self.noise, self.robust_start, self.robust_end, self.rigid_sigma, self.point_sigma, self.bone_sigma,
               self.focal_sigma, self.principal_sigma, self.camera_acceleration_sigma, self.pair_rotation_sigma) <= 0:
            raise ValueError("bundle adjustment spreads and robust scales must be positive")
        if self.stages < 1 or self.iterations < 0:
            raise ValueError(f"need at least one stage and no negative iterations, got {self.stages}, {self.iterations}")


def robust_scales(settings: BundleSettings) -> list[float]:
    """The robust scale of each stage, image units."""
    if settings.stages == 1:
        return [settings.robust_end]
    ratio = settings.robust_end / settings.robust_start
    return [settings.robust_start * ratio ** (i / (settings.stages - 1)) for i in range(settings.stages)]


def _reprojection(problem: BundleProblem) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Camera-frame points ``(K, T, N, 3)``, projections and residuals ``(K, T, N, 2)``."""
    in_cam = world_to_camera(problem.points[None], problem.cam_rot, problem.cam_pos)
    uv = project(in_cam, problem.focal[:, None])
    if problem.principal is not None:
        uv = uv + problem.principal[:, None, None]
    return in_cam, uv, uv - problem.uv


def squared_errors(problem: BundleProblem) -> torch.Tensor:
    """``(K, T, N)`` squared reprojection errors, image units squared."""
    return (_reprojection(problem)[2] ** 2).sum(-1)


def _rigid(problem: BundleProblem) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per frame and pair: child-minus-parent vectors ``(T, P, 3)``, distances and bone lengths ``(T, P)``."""
    child, parent, bone = problem.pairs.unbind(-1)
    span = problem.points[:, child] - problem.points[:, parent]
    return span, span.norm(dim=-1), problem.lengths[bone].expand(span.shape[:2])


def _log_ratio(value: torch.Tensor, prior: torch.Tensor) -> torch.Tensor:
    return torch.log(value / prior)


def size_weights(lengths: torch.Tensor, counts: torch.Tensor) -> torch.Tensor:
    """``(B,)`` weights, summing to 1, of ``B`` bones' log length ratios in the body's size: each
    bone's ``(B,)`` length (metres) times the ``(B,)`` number of times it occurs in the body. Holding
    their weighted mean at 0 keeps the body's total length (to first order); an unweighted mean lets
    a short bone halve while the long ones grow (seen: hips and head top at 0.5-0.64 of their start,
    legs and arms at 1.24-1.44, the body 25 % too large, on a clip with exact 2D)."""
    if lengths.ndim != 1 or counts.shape != lengths.shape:
        raise ValueError(f"lengths and counts must both be (B,), got {tuple(lengths.shape)} and {tuple(counts.shape)}")
    weights = counts.to(lengths.dtype) * lengths
    if not bool((weights >= 0).all()) or not float(weights.sum()) > 0:
        raise ValueError("lengths and counts must be non-negative, with some bone of positive length counted")
    return weights / weights.sum()


def _pair_size_weights(problem: BundleProblem) -> torch.Tensor:
    """:func:`size_weights` of the rigid bones at their prior lengths, each as often as a pair spans it."""
    return size_weights(problem.prior_lengths, torch.bincount(problem.pairs[:, 2], minlength=problem.lengths.shape[0]))


def geman_mcclure(squared: torch.Tensor, scale: float) -> torch.Tensor:
    """Robust ``rho(e) = e^2 s^2 / (e^2 + s^2)`` of squared residuals ``e^2`` (``~e^2`` for small ``e``)."""
    s2 = scale * scale
    return squared * s2 / (squared + s2)


def _angular_velocity(rotations: torch.Tensor) -> torch.Tensor:
    """``(K, T - 1, 3)`` ``log(R_t^T R_{t+1})`` of ``(K, T, 3, 3)`` rotations: radians per frame, camera frame."""
    return small_matrix_to_rotvec(rotations[:, :-1].transpose(-1, -2) @ rotations[:, 1:])


def _camera_smoothness(problem: BundleProblem, settings: BundleSettings) -> torch.Tensor:
    """The moving views' acceleration cost (a scalar)."""
    moving = problem.moving
    if not bool(moving.any()) or problem.uv.shape[1] < 3:
        return problem.points.new_zeros(())
    rate2 = problem.rate**2
    total = ((_angular_velocity(problem.cam_rot[moving]).diff(dim=1) * rate2 / settings.camera_acceleration_sigma) ** 2).sum()
    return total + ((problem.cam_pos[moving].diff(n=2, dim=1) * rate2 / settings.camera_acceleration_sigma) ** 2).sum()


def cost(problem: BundleProblem, settings: BundleSettings, robust: float) -> torch.Tensor:
    """The objective (a scalar): robust reprojection plus rigid bones plus priors."""
    _, _, residual = _reprojection(problem)
    total = (problem.weight * geman_mcclure((residual**2).sum(-1), robust)).sum() / settings.noise**2
    _, distance, length = _rigid(problem)
    total = total + (((distance - length) / settings.rigid_sigma) ** 2).sum()
    total = total + (((problem.points - problem.prior_points) / settings.point_sigma) ** 2).sum()
    bones = _log_ratio(problem.lengths, problem.prior_lengths)
    total = total + (((bones - (_pair_size_weights(problem) * bones).sum()) / settings.bone_sigma) ** 2).sum()
    total = total + ((_log_ratio(problem.focal, problem.prior_focal) / settings.focal_sigma) ** 2).sum()
    if problem.principal is not None:
        total = total + ((problem.principal / settings.principal_sigma) ** 2).sum()
    return total + _camera_smoothness(problem, settings) + _pair_cost(problem, settings)


def pair_residuals(cam_rot: torch.Tensor, view_pairs: torch.Tensor, pair_rotations: torch.Tensor
                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """``((P, T, 3) log(N^T R_a^T R_b), (P, T, 3, 3) R_a^T R_b)``, radians, of ``(K, T, 3, 3)``
    world-from-camera rotations for ``(P, 2)`` view pairs ``(a, b)`` and their ``(P, T, 3, 3)``
    expected relative rotations ``N``."""
    a, b = view_pairs.unbind(-1)
    relative = cam_rot[a].transpose(-1, -2) @ cam_rot[b]
    return small_matrix_to_rotvec(pair_rotations.transpose(-1, -2) @ relative), relative


def pair_cost(cam_rot: torch.Tensor, view_pairs: torch.Tensor, pair_rotations: torch.Tensor,
              pair_weight: torch.Tensor) -> torch.Tensor:
    """The view pairs' weighted squared rotation residuals (:func:`pair_residuals`; ``(P, T)``
    ``pair_weight``) summed, radians^2 (a scalar, before the prior's spread)."""
    residual, _ = pair_residuals(cam_rot, view_pairs, pair_rotations)
    return (pair_weight * (residual**2).sum(-1)).sum()


def _pair_cost(problem: BundleProblem, settings: BundleSettings) -> torch.Tensor:
    """The view pairs' relative rotation prior (a scalar)."""
    if problem.view_pairs is None or len(problem.view_pairs) == 0:
        return problem.points.new_zeros(())
    return pair_cost(problem.cam_rot, problem.view_pairs, problem.pair_rotations, problem.pair_weight) / settings.pair_rotation_sigma**2


def _camera_index(layout: np.ndarray, views: int, parameter: int) -> np.ndarray:
    """``(K,)`` the unknowns of one shared camera parameter (:data:`_FOCAL`, :data:`_PRINCIPAL`) of every view."""
    return layout[0, parameter: views * CAMERA_PARAMETERS: CAMERA_PARAMETERS]


def parameter_layout(moving: np.ndarray, frames: int, bones: int) -> tuple[np.ndarray, int]:
    """Where each frame's camera and bone parameters sit in the vector of unknowns (the points aside).

    First the parameters shared by all frames (the static views' :data:`CAMERA_PARAMETERS` each,
    the moving views' focal lengths and principal points, the bones'), then the moving views'
    rotations and centres frame by frame (so that the system is banded in time).

    Returns:
        ``((T, 9 K + B) indices, number of unknowns)``: row ``t`` lists view 0's 9 parameters
        (rotation, centre, log focal, principal point), view 1's, ..., then the bones'.
    """
    views = len(moving)
    static, moving_views = np.flatnonzero(~moving), np.flatnonzero(moving)
    layout = np.empty((frames, views, CAMERA_PARAMETERS), dtype=np.int64)
    layout[:, static] = CAMERA_PARAMETERS * np.arange(len(static))[:, None] + np.arange(CAMERA_PARAMETERS)
    offset = CAMERA_PARAMETERS * len(static)
    shared = CAMERA_PARAMETERS - POSE_PARAMETERS
    layout[:, moving_views, POSE_PARAMETERS:] = offset + shared * np.arange(len(moving_views))[:, None] + np.arange(shared)
    offset += shared * len(moving_views)
    bone_index = np.broadcast_to(offset + np.arange(bones), (frames, bones))
    offset += bones
    pose = POSE_PARAMETERS
    slots = (np.arange(frames)[:, None, None] * len(moving_views) + np.arange(len(moving_views))[:, None]) * pose
    layout[:, moving_views, :pose] = offset + slots + np.arange(pose)
    return np.concatenate([layout.reshape(frames, -1), bone_index], axis=1), offset + frames * len(moving_views) * pose


@dataclass(frozen=True)
class _System:
    """Gauss-Newton normal equations of the IRLS-weighted objective at the current values.

    Attributes:
        hpp: ``(T, 3N, 3N)`` points' blocks; gp: ``(T, 3N)``.
        hpl: ``(T, 3N, L)`` points against the frame's ``L = 9 K + B`` camera and bone parameters.
        hll: ``(T, L, L)`` those parameters' own per-frame terms (reprojection, rigid bones); gl: ``(T, L)``.
        prior: ``(U, U)`` priors and smoothness over the ``U`` unknowns (sparse entries, duplicates to
            be summed); gprior: ``(U,)``.
        layout: ``(T, L)`` :func:`parameter_layout`.
        moving_unknowns: how many of the unknowns, the last ones, are the moving views' poses.
    """

    hpp: torch.Tensor
    gp: torch.Tensor
    hpl: torch.Tensor
    hll: torch.Tensor
    gl: torch.Tensor
    prior: sparse.coo_matrix
    gprior: np.ndarray
    layout: np.ndarray
    moving_unknowns: int


def _acceleration_blocks(rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Moving cameras' rotation accelerations ``a_t = w_{t+1} - w_t``, ``w_t = log(R_t^T R_{t+1})``
    (radians per frame^2), and their Jacobian blocks for ``R_t <- R_t exp([d_t]_x)``.

    ``dw_t/dd_t = -J_r^-1(w_t) Q_t^T`` and ``dw_t/dd_{t+1} = J_r^-1(w_t)`` with ``Q_t = R_t^T R_{t+1}``.

    Args:
        rotations: ``(..., T, 3, 3)``.

    Returns:
        ``((..., T - 2, 3) a, (..., T - 2, 3, 3, 3) blocks)``: ``blocks[..., t, i] = da_t / dd_{t+i}``.
    """
    relative = np.swapaxes(rotations[..., :-1, :, :], -1, -2) @ rotations[..., 1:, :, :]
    velocity = small_matrix_to_rotvec(relative)
    inverse = rotvec_to_inverse_right_jacobian(velocity)
    before, after = -inverse @ np.swapaxes(relative, -1, -2), inverse  # dw_t/dd_t, dw_t/dd_{t+1}
    blocks = np.stack([-before[..., :-1, :, :], before[..., 1:, :, :] - after[..., :-1, :, :], after[..., 1:, :, :]], axis=-3)
    return velocity[..., 1:, :] - velocity[..., :-1, :], blocks


def _band_terms(residual: np.ndarray, blocks: np.ndarray, index: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Gauss-Newton terms of residuals over three consecutive frames (of each of ``...`` series).

    Args:
        residual: ``(..., T - 2, D)``; blocks: ``(..., T - 2, 3, D, P)``, ``d residual_t / d x_{t+i}``;
        index: ``(..., T, P)`` each frame's unknowns.

    Returns:
        ``(rows, cols, values)`` of ``J^T J`` and ``(positions, values)`` of ``J^T r``.
    """
    count = residual.shape[-2]
    hessian = np.einsum("...tidp,...tjdq->...tijpq", blocks, blocks)  # (..., T - 2, 3, 3, P, P)
    frame = np.arange(count)[:, None] + np.arange(3)  # (T - 2, 3): frame t + i
    near = index[..., frame, :]  # (..., T - 2, 3, P)
    rows, cols = np.broadcast_arrays(near[..., :, None, :, None], near[..., None, :, None, :])
    grad = np.einsum("...tidp,...td->...tip", blocks, residual)
    return rows.reshape(-1), cols.reshape(-1), hessian.reshape(-1), near.reshape(-1), grad.reshape(-1)


def _prior_terms(problem: BundleProblem, settings: BundleSettings, layout: np.ndarray, size: int
                 ) -> tuple[sparse.coo_matrix, np.ndarray]:
    """The priors' and smoothness terms' Hessian ``(U, U)`` (its entries, duplicates to be summed)
    and gradient ``(U,)`` (float64 numpy)."""
    views, frames = problem.uv.shape[:2]
    bones = problem.lengths.shape[0]
    rows, cols, values = [], [], []
    gradient = np.zeros(size)

    def add(jacobian: np.ndarray, residual: np.ndarray, index: np.ndarray) -> None:
        """A block of residuals ``residual`` with the dense (small) ``jacobian`` over the unknowns ``index``."""
        rows.append(np.repeat(index, len(index)))
        cols.append(np.tile(index, len(index)))
        values.append((jacobian.T @ jacobian).reshape(-1))
        np.add.at(gradient, index, jacobian.T @ residual)

    # Bone lengths: the log ratios' spread around their size-weighted mean, and a stiff ridge on that mean.
    bone_index = layout[0, views * CAMERA_PARAMETERS:]
    log_bones = tensor_to_numpy(_log_ratio(problem.lengths, problem.prior_lengths))
    weights = tensor_to_numpy(_pair_size_weights(problem))[None]
    centred = np.eye(bones) - weights
    add(centred / settings.bone_sigma, centred @ log_bones / settings.bone_sigma, bone_index)
    ridge = np.sqrt(_MEAN_RIDGE) * bones * weights
    add(ridge, ridge @ log_bones, bone_index)
    # Focal lengths and principal points.
    log_focal = tensor_to_numpy(_log_ratio(problem.focal, problem.prior_focal))
    add(np.eye(views) / settings.focal_sigma, log_focal / settings.focal_sigma,
        _camera_index(layout, views, _FOCAL))
    if problem.principal is not None:
        principal = tensor_to_numpy(problem.principal).reshape(-1)
        add(np.eye(2 * views) / settings.principal_sigma, principal / settings.principal_sigma,
            np.stack([_camera_index(layout, views, i) for i in _PRINCIPAL], axis=-1).reshape(-1))
    # Moving views: accelerations of rotation and centre.
    moving = np.flatnonzero(tensor_to_numpy(problem.moving).astype(bool))
    if frames >= 3 and len(moving):
        scale = problem.rate**2 / settings.camera_acceleration_sigma
        index = layout[:, : views * CAMERA_PARAMETERS].reshape(frames, views, CAMERA_PARAMETERS)
        index = np.swapaxes(index[:, moving, :POSE_PARAMETERS], 0, 1)  # (M, T, 6)
        turn, turn_blocks = _acceleration_blocks(tensor_to_numpy(problem.cam_rot[moving]))
        move = np.diff(tensor_to_numpy(problem.cam_pos[moving]), n=2, axis=1)
        second = np.broadcast_to(np.array([1.0, -2.0, 1.0])[:, None, None] * np.eye(3), move.shape[:-1] + (3, 3, 3))
        for residual, blocks, unknowns in ((turn, turn_blocks, index[..., :3]), (move, second, index[..., 3:])):
            r, c, v, at, g = _band_terms(residual * scale, blocks * scale, unknowns)
            rows.append(r)
            cols.append(c)
            values.append(v)
            np.add.at(gradient, at, g)
    # View pairs: r = log(N^T R_a^T R_b) moves by J_r^-1(r) (d_b - A^T d_a), A = R_a^T R_b.
    if problem.view_pairs is not None and len(problem.view_pairs):
        residual, relative = (tensor_to_numpy(x) for x in pair_residuals(problem.cam_rot, problem.view_pairs, problem.pair_rotations))
        inverse = rotvec_to_inverse_right_jacobian(residual)  # (P, T, 3, 3)
        scale = np.sqrt(tensor_to_numpy(problem.pair_weight))[..., None, None] / settings.pair_rotation_sigma
        blocks = np.concatenate([-inverse @ np.swapaxes(relative, -1, -2), inverse], axis=-1) * scale  # (P, T, 3, 6)
        pairs = problem.view_pairs.cpu().numpy()
        index = np.concatenate([layout[:, pairs[:, 0, None] * CAMERA_PARAMETERS + np.arange(3)],
                                layout[:, pairs[:, 1, None] * CAMERA_PARAMETERS + np.arange(3)]], axis=-1)  # (T, P, 6)
        index = np.swapaxes(index, 0, 1)  # (P, T, 6)
        hessian = np.einsum("ptdi,ptdj->ptij", blocks, blocks)
        rows.append(np.broadcast_to(index[..., :, None], hessian.shape).reshape(-1))
        cols.append(np.broadcast_to(index[..., None, :], hessian.shape).reshape(-1))
        values.append(hessian.reshape(-1))
        np.add.at(gradient, index.reshape(-1), np.einsum("ptdi,ptd->pti", blocks, residual * scale[..., 0]).reshape(-1))
    prior = sparse.coo_matrix((np.concatenate(values), (np.concatenate(rows), np.concatenate(cols))), shape=(size, size))
    return prior, gradient


@dataclass(frozen=True)
class _Linearised:
    """The reprojection residuals linearised at the current values (``K`` views, ``T`` frames, ``N`` points).

    Attributes:
        in_cam: ``(K, T, N, 3)`` camera-frame points; uv, residual: ``(K, T, N, 2)`` image units.
        weight: ``(K, T, N)`` IRLS weights over the noise variance (0 behind a camera).
        d_proj: ``(K, T, N, 2, 3)`` d(uv)/d(camera point).
        j_point: ``(K, T, N, 2, 3)`` d(uv)/d(world point).
    """

    in_cam: torch.Tensor
    uv: torch.Tensor
    residual: torch.Tensor
    weight: torch.Tensor
    d_proj: torch.Tensor
    j_point: torch.Tensor


def _linearised(problem: BundleProblem, settings: BundleSettings, robust: float) -> _Linearised:
    """The :class:`_Linearised` reprojection of the problem at robust scale ``robust``."""
    in_cam, uv, residual = _reprojection(problem)
    # IRLS weight of Geman-McClure: rho'(e^2) = s^4 / (e^2 + s^2)^2; points behind a camera carry none.
    squared = (residual**2).sum(-1)
    s2 = robust * robust
    weight = problem.weight * s2 * s2 / (squared + s2) ** 2 / settings.noise**2
    weight = weight * (in_cam[..., 2] > MIN_DEPTH)
    depth = in_cam[..., 2].clamp_min(MIN_DEPTH)
    f = problem.focal[:, None, None, None, None]
    q = in_cam[..., :2] / depth[..., None]
    zeros = torch.zeros_like(depth)
    one = torch.ones_like(depth)
    # d(uv)/d(camera point): f / z [[1, 0, -x/z], [0, 1, -y/z]]
    d_proj = torch.stack([torch.stack([one, zeros, -q[..., 0]], -1), torch.stack([zeros, one, -q[..., 1]], -1)], -2)
    scale = f / depth[..., None, None]
    d_proj = d_proj * scale  # (K, T, N, 2, 3)
    # d(uv)/d(world point) = d_proj R^T: row a is f / z (R^T[a] - q_a R^T[2]) (written out: a batch of
    # tiny matrix products is slow on a CPU).
    rot_t = problem.cam_rot.transpose(-1, -2)[:, :, None]  # (K, T, 1, 3, 3)
    j_point = (rot_t[..., :2, :] - q[..., None] * rot_t[..., 2:, :]) * scale
    return _Linearised(in_cam, uv, residual, weight, d_proj, j_point)


def view_information(problem: BundleProblem, settings: BundleSettings, robust: float) -> torch.Tensor:
    """``(T, N, 3, 3)`` what the views alone tell of each point through the current cameras: the
    information matrix of its reprojection residuals (IRLS-weighted at ``robust``), metres^-2.  Small
    along a direction the views hardly see (the depth of two cameras facing each other)."""
    lin = _linearised(problem, settings, robust)
    return _summed_over_views(lin.weight[..., None, None] * lin.j_point, lin.j_point)


def _summed_over_views(weighted_jacobian: torch.Tensor, jacobian: torch.Tensor) -> torch.Tensor:
    """``(T, N, 3, 3)`` sum over the views of ``(W J)^T J`` for ``(K, T, N, 2, 3)`` point Jacobians."""
    return _image_gram(weighted_jacobian, jacobian).sum(0)


def _image_gram(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``(..., I, J)`` ``a^T b`` of ``(..., 2, I)`` and ``(..., 2, J)`` Jacobians of one image point
    (the sum over its two coordinates written out: a batch of tiny matrix products is slow on a CPU)."""
    return a[..., 0, :, None] * b[..., 0, None, :] + a[..., 1, :, None] * b[..., 1, None, :]


def _normal_equations(problem: BundleProblem, settings: BundleSettings, robust: float) -> _System:
    """The :class:`_System` of the problem at robust scale ``robust``."""
    views, frames, points = problem.weight.shape
    bones = problem.lengths.shape[0]
    dtype, device = problem.points.dtype, problem.points.device
    free = settings.free_cameras  # else only the points' terms are needed
    lin = _linearised(problem, settings, robust)
    in_cam, uv, residual, weight, d_proj, j_point = lin.in_cam, lin.uv, lin.residual, lin.weight, lin.d_proj, lin.j_point
    wj_point = weight[..., None, None] * j_point
    # The points' per-frame blocks as (T, N, N, 3, 3): each point's own terms on the diagonal.
    blocks = torch.zeros(frames, points * points, 3, 3, dtype=dtype, device=device)
    on_diagonal = torch.arange(points, device=device) * (points + 1)
    blocks[:, on_diagonal] = _summed_over_views(wj_point, j_point)
    gp = (wj_point * residual[..., None]).sum((0, -2))  # (T, N, 3)
    # Points-cameras block and the cameras' own, per frame (the point's two image coordinates summed
    # as one axis of 2N rows).
    if free:
        # R exp([d]) -> X_cam moves by [X_cam]_x d: row a of d_proj [X_cam]_x is d_proj[a] x X_cam.
        j_rot = torch.linalg.cross(d_proj, in_cam[..., None, :].expand_as(d_proj), dim=-1)
        # d(uv)/d(log f) is the projection before the principal point's offset; d(uv)/d(principal) is 1
        # where the principal points are unknowns (else their columns are 0: held at the centre).
        centred = uv if problem.principal is None else uv - problem.principal[:, None, None]
        j_principal = torch.eye(2, dtype=dtype, device=device).expand(*uv.shape[:-1], 2, 2) * float(problem.principal is not None)
        j_cam = torch.cat([j_rot, -j_point, centred[..., None], j_principal], dim=-1)  # (K, T, N, 2, 9)
        wj_cam = (weight[..., None, None] * j_cam).reshape(views, frames, 2 * points, CAMERA_PARAMETERS)
        hpc = _image_gram(wj_point, j_cam).permute(1, 2, 3, 0, 4)  # (T, N, 3, K, 9)
        flat_cam = j_cam.reshape(views, frames, 2 * points, CAMERA_PARAMETERS)
        hcc = (wj_cam.transpose(-1, -2) @ flat_cam).transpose(0, 1)  # (T, K, 9, 9)
        gc = (wj_cam.transpose(-1, -2) @ residual.reshape(views, frames, 2 * points, 1))[..., 0].transpose(0, 1)  # (T, K, 9)
    # Rigid bones: e = (|p_c - p_p| - L_b) / sigma, de/dp_child = u = -de/dp_parent.
    span, distance, length = _rigid(problem)
    child, parent, bone = problem.pairs.unbind(-1)
    unit = span / distance.clamp_min(1e-9)[..., None] / settings.rigid_sigma  # de/dp_child
    error = (distance - length) / settings.rigid_sigma
    outer = unit[..., :, None] * unit[..., None, :]  # (T, P, 3, 3)
    blocks.index_add_(1, torch.cat([child * (points + 1), parent * (points + 1), child * points + parent, parent * points + child]),
                      torch.cat([outer, outer, -outer, -outer], dim=1))
    gp = gp.index_add(1, torch.cat([child, parent]), torch.cat([unit, -unit], dim=1) * error.repeat(1, 2)[..., None])
    # de/d(log L_b) = -L_b / sigma (the geometric mean's direction is fixed by the prior's ridge).
    de_dbone = -length / settings.rigid_sigma  # (T, P)
    j_bone = torch.zeros(frames, len(problem.pairs), bones, dtype=dtype, device=device)
    j_bone[:, torch.arange(len(problem.pairs)), bone] = de_dbone
    across = unit * de_dbone[..., None]  # (T, P, 3): the child's row of Hpb for its pair's bone
    hpb = torch.zeros(frames, points * bones, 3, dtype=dtype, device=device)
    hpb.index_add_(1, torch.cat([child * bones + bone, parent * bones + bone]), torch.cat([across, -across], dim=1))
    hpb = hpb.reshape(frames, points, bones, 3).transpose(-1, -2)  # (T, N, 3, B)
    # The point prior.
    hpp = blocks.reshape(frames, points, points, 3, 3).transpose(2, 3).reshape(frames, 3 * points, 3 * points)
    hpp.diagonal(dim1=-2, dim2=-1).add_(1.0 / settings.point_sigma**2)
    gp = gp.reshape(frames, 3 * points) + (problem.points - problem.prior_points).reshape(frames, -1) / settings.point_sigma**2
    if not free:
        none = torch.zeros(frames, 0, dtype=dtype, device=device)
        return _System(hpp, gp, none[:, None].expand(frames, 3 * points, 0), none[..., None], none, sparse.coo_matrix((0, 0)),
                       np.zeros(0), np.zeros((frames, 0), dtype=np.int64), 0)
    cams = views * CAMERA_PARAMETERS
    hll = torch.zeros(frames, cams + bones, cams + bones, dtype=dtype, device=device)
    for k in range(views):
        block = slice(k * CAMERA_PARAMETERS, (k + 1) * CAMERA_PARAMETERS)
        hll[:, block, block] = hcc[:, k]
    hll[:, cams:, cams:] = torch.einsum("tpa,tpb->tab", j_bone, j_bone)
    gl = torch.cat([gc.reshape(frames, cams), torch.einsum("tpb,tp->tb", j_bone, error)], dim=-1)
    hpl = torch.cat([hpc.reshape(frames, 3 * points, cams), hpb.reshape(frames, 3 * points, bones)], dim=-1)
    layout, size = parameter_layout(problem.moving.cpu().numpy().astype(bool), frames, bones)
    prior, gprior = _prior_terms(problem, settings, layout, size)
    moving_unknowns = frames * POSE_PARAMETERS * int(problem.moving.sum())
    return _System(hpp, gp, hpl, hll, gl, prior, gprior, layout, moving_unknowns)


def gradient(system: _System) -> tuple[torch.Tensor, np.ndarray]:
    """``J^T r`` of the system: ``((T, 3N) points, (U,) the other unknowns)``."""
    g = system.gprior.copy()
    np.add.at(g, system.layout.reshape(-1), system.gl.detach().cpu().numpy().reshape(-1))
    return system.gp, g


def _frozen(problem: BundleProblem, settings: BundleSettings, layout: np.ndarray, size: int) -> np.ndarray:
    """``(U,)`` bool: the unknowns held fixed."""
    views = problem.cam_rot.shape[0]
    frozen = np.zeros(size, dtype=bool)
    if not settings.free_cameras:
        frozen[:] = True
        return frozen
    if not settings.free_focal:
        frozen[_camera_index(layout, views, _FOCAL)] = True
    if problem.principal is None:
        for parameter in _PRINCIPAL:
            frozen[_camera_index(layout, views, parameter)] = True
    return frozen


def _scatter(blocks: np.ndarray, layout: np.ndarray, size: int, static: bool,
             entries: tuple[np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray | sparse.csr_matrix:
    """Sum per-frame ``(T, L, L)`` blocks and further ``(rows, cols, values)`` entries into the
    ``(U, U)`` system (dense when every frame shares its unknowns: no view moves)."""
    rows, cols, values = entries
    if static:
        out = np.zeros((size, size))
        out[np.ix_(layout[0], layout[0])] = blocks.sum(0)
        np.add.at(out, (rows, cols), values)
        return out
    frames, width = layout.shape
    block_rows = np.broadcast_to(layout[:, :, None], (frames, width, width)).reshape(-1)
    block_cols = np.broadcast_to(layout[:, None, :], (frames, width, width)).reshape(-1)
    return sparse.coo_matrix((np.concatenate([blocks.reshape(-1), values]),
                              (np.concatenate([block_rows, rows]), np.concatenate([block_cols, cols]))), shape=(size, size)).tocsr()


def _solve_bordered(matrix: sparse.csr_matrix, rhs: np.ndarray, free: np.ndarray, border: int) -> np.ndarray:
    """Solve the free unknowns of a symmetric positive definite ``(U, U)`` system whose unknowns from
    ``border`` on (the moving views' poses, all free) form a band, coupled to a dense border before
    them: banded Cholesky of the band, then the border's Schur complement.

    Returns:
        ``(len(free),)`` the solution over ``free`` (ascending indices).
    """
    matrix = sparse.csr_matrix(matrix)
    edge = free[free < border]
    band = matrix[border:, border:].tocoo()
    upper = band.col >= band.row
    width = int((band.col - band.row)[upper].max(initial=0))
    banded = np.zeros((width + 1, band.shape[0]))
    banded[width + band.row[upper] - band.col[upper], band.col[upper]] = band.data[upper]
    factor = linalg.cholesky_banded(banded)
    coupling = matrix[border:][:, edge].toarray()  # (M, E)
    solved = linalg.cho_solve_banded((factor, False), np.concatenate([rhs[border:, None], coupling], axis=1))
    inner_rhs, inner_coupling = solved[:, 0], solved[:, 1:]
    schur = matrix[edge][:, edge].toarray() - coupling.T @ inner_coupling
    outer = np.linalg.solve(schur, rhs[edge] - coupling.T @ inner_rhs)
    return np.concatenate([outer, inner_rhs - inner_coupling @ outer])


def _step(problem: BundleProblem, settings: BundleSettings, system: _System, damping: float) -> BundleProblem:
    """The problem moved by one damped Gauss-Newton step (Schur complement on the points)."""
    frames = system.layout.shape[0]
    views = problem.cam_rot.shape[0]
    size = system.prior.shape[0]
    static = not bool(problem.moving.any())
    hpp = system.hpp.clone()
    hpp.diagonal(dim1=-2, dim2=-1).mul_(1.0 + damping).add_(damping * 1e-9)
    # With Hpp = L L^T: the points' step is -L^-T (w + W d) for w = L^-1 gp, W = L^-1 Hpl and the
    # other unknowns' step d, which solves the reduced system (Hll - W^T W) d = -(gl - W^T w).
    chol = torch.linalg.cholesky(hpp)
    w = torch.linalg.solve_triangular(chol, system.gp[..., None], upper=False)  # (T, 3N, 1)
    frozen = _frozen(problem, settings, system.layout, size)
    if frozen.all():
        y = torch.linalg.solve_triangular(chol.transpose(-1, -2), w, upper=True)[..., 0]
        return replace(problem, points=problem.points - y.reshape(frames, -1, 3))
    delta = np.zeros(size)
    coupling = torch.linalg.solve_triangular(chol, system.hpl, upper=False)  # W, (T, 3N, L)
    reduced = system.hll - coupling.transpose(-1, -2) @ coupling
    # Levenberg-Marquardt damping of the unknowns' own curvature (before the points' elimination).
    diagonal = system.prior.diagonal()
    np.add.at(diagonal, system.layout.reshape(-1),
              torch.diagonal(system.hll, dim1=-2, dim2=-1).cpu().numpy().reshape(-1))
    unknowns = np.arange(size)
    entries = (np.concatenate([system.prior.row, unknowns]), np.concatenate([system.prior.col, unknowns]),
               np.concatenate([system.prior.data, damping * (diagonal + 1e-9)]))
    schur = _scatter(reduced.cpu().numpy(), system.layout, size, static, entries)
    rhs = gradient(system)[1]
    np.add.at(rhs, system.layout.reshape(-1), -(coupling.transpose(-1, -2) @ w)[..., 0].cpu().numpy().reshape(-1))
    free = np.flatnonzero(~frozen)
    if static:
        delta[free] = -np.linalg.solve(schur[np.ix_(free, free)], rhs[free])
    else:
        delta[free] = -_solve_bordered(schur, rhs, free, size - system.moving_unknowns)
    local = torch.as_tensor(delta[system.layout], dtype=w.dtype, device=w.device)  # (T, L)
    delta_points = -torch.linalg.solve_triangular(chol.transpose(-1, -2), w + coupling @ local[..., None], upper=True)[..., 0]
    cams = local[:, : views * CAMERA_PARAMETERS].reshape(frames, views, CAMERA_PARAMETERS).transpose(0, 1)  # (K, T, 9)
    bone_step = local[0, views * CAMERA_PARAMETERS:]
    return replace(
        problem,
        points=problem.points + delta_points.reshape(frames, -1, 3),
        cam_rot=problem.cam_rot @ rotvec_to_matrix(cams[..., :3]),
        cam_pos=problem.cam_pos + cams[..., 3:6],
        focal=problem.focal * torch.exp(cams[:, 0, _FOCAL]),
        principal=None if problem.principal is None else problem.principal + cams[:, 0, list(_PRINCIPAL)],
        lengths=problem.lengths * torch.exp(bone_step - (_pair_size_weights(problem) * bone_step).sum()),
    )


def adjust(problem: BundleProblem, settings: BundleSettings, deadline: float | None = None) -> BundleProblem:
    """Minimise :func:`cost` by Levenberg-Marquardt, stage by stage over :func:`robust_scales`
    (at most ``settings.iterations`` steps per stage; fewer once a step gains under
    :data:`STAGE_TOLERANCE` of the cost).

    Returns:
        the problem with the solved points, cameras, focal lengths, principal points (where
        estimated) and bone lengths (the data and
        priors unchanged).  With ``deadline`` (a :func:`time.perf_counter` value) it stops early.
    """
    damping = 1e-3
    for robust in robust_scales(settings):
        current = cost(problem, settings, robust)
        for _ in range(settings.iterations):
            if deadline is not None and time.perf_counter() > deadline:
                return problem
            system = _normal_equations(problem, settings, robust)
            for _attempt in range(8):
                try:
                    candidate = _step(problem, settings, system, damping)
                except (np.linalg.LinAlgError, torch.linalg.LinAlgError):  # not positive definite: damp more
                    damping *= 4.0
                    continue
                value = cost(candidate, settings, robust)
                if bool(torch.isfinite(value)) and value < current:
                    gain = float((current - value) / current.clamp_min(1e-300))
                    problem, current = candidate, value
                    damping = max(damping / 3.0, 1e-7)
                    break
                damping *= 4.0
            else:
                break
            if gain < STAGE_TOLERANCE:
                break
    return problem


def point_information(problem: BundleProblem, settings: BundleSettings, robust: float) -> torch.Tensor:
    """``(T, N, 3, 3)`` each point's information matrix from its own residuals (reprojection, the
    point prior and the rigid bones' diagonal part) at the current values: the inverse of its
    Gaussian uncertainty, metres^-2."""
    hpp = _normal_equations(problem, replace(settings, free_cameras=False), robust).hpp  # the points' terms only
    frames, points = problem.points.shape[:2]
    blocks = hpp.reshape(frames, points, 3, points, 3)
    index = torch.arange(points, device=hpp.device)
    return blocks[:, index, :, index, :].transpose(0, 1)


def smooth_points(points: np.ndarray, information: np.ndarray, rate: float, acceleration_sigma: float) -> np.ndarray:
    """Points smoothed in time: per point, the minimiser of ``sum_t (p_t - x_t)^T I_t (p_t - x_t) +
    sum_t |rate^2 (p_{t+1} - 2 p_t + p_{t-1})|^2 / sigma^2`` (a Gaussian smoother with each frame's
    ``(3, 3)`` information ``I_t``; one sparse solve per point).

    Args:
        points: ``(T, N, 3)`` metres.
        information: ``(T, N, 3, 3)`` metres^-2.
        rate: frames per second.
        acceleration_sigma: acceleration spread, metres / s^2.
    """
    frames, count = points.shape[:2]
    if frames < 3:
        return points.copy()
    second = sparse.diags([1.0, -2.0, 1.0], [0, 1, 2], shape=(frames - 2, frames))
    smoothness = sparse.kron(second.T @ second, sparse.eye(3)) * (rate**2 / acceleration_sigma) ** 2
    # The (3T, 3T) block diagonal of each point's information: entry (3t + i, 3t + j) holds I_t[i, j].
    block = 3 * np.arange(frames)[:, None, None]
    rows = np.broadcast_to(block + np.arange(3)[None, :, None], (frames, 3, 3)).reshape(-1)
    cols = np.broadcast_to(block + np.arange(3)[None, None, :], (frames, 3, 3)).reshape(-1)
    out = np.empty_like(points)
    for n in range(count):
        data = sparse.csc_matrix((information[:, n].reshape(-1), (rows, cols)), shape=(3 * frames, 3 * frames))
        rhs = (information[:, n] @ points[:, n, :, None])[..., 0].reshape(-1)
        out[:, n] = sparse_linalg.spsolve((data + smoothness).tocsc(), rhs).reshape(frames, 3)
    return out
