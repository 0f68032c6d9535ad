"""Bundle adjustment with the person as the calibration object, solved by Levenberg-Marquardt.

The unknowns are free 3D points per frame (a person's joints), one static pinhole camera per view
(world-from-camera rotation, centre, focal length in image units) and the lengths of a few rigid
bones shared by all frames (each a pair of points one bone apart).  The objective, a sum of squared
normalised errors:

* confidence-weighted Geman-McClure reprojection error of every point in every view (image units,
  perspective projection :func:`flex2anim.camera.project`), the robust scale annealed from large to
  small over the solve (graduated non-convexity);
* the rigid bones: each pair's distance near its bone's length in every frame;
* priors: the points near a given body (weak: it fixes the gauge), the bone lengths' log ratios to
  their start (the lengths' geometric mean is fixed: absolute scale is not observable), the focal
  lengths' log ratios to their start.

No residual couples two frames' points, so the normal equations have one dense ``3N x 3N`` block
per frame plus the cameras' and bones' globals; the points are eliminated with the Schur complement
(Triggs et al., "Bundle adjustment, a modern synthesis", 2000), which makes each step cost a batch of
small Cholesky solves.  Camera rotations are updated multiplicatively, ``R <- R exp([delta]_x)``.

Everything is float64 torch; shapes: ``K`` views, ``T`` frames, ``N`` points, ``B`` rigid bones.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
import torch
from scipy import sparse
from scipy.sparse import linalg as sparse_linalg

from flex2anim.camera import MIN_DEPTH, project, world_to_camera
from flex2anim.rotations import cross_matrix, rotvec_to_matrix

#: Parameters of one camera in the solve: rotation correction (3), centre correction (3), log focal (1).
CAMERA_PARAMETERS = 7
#: Stiffness of the constraint keeping the bone lengths' geometric mean.
_MEAN_RIDGE = 1e6


@dataclass(frozen=True)
class BundleProblem:
    """Data and start of one bundle adjustment (float64 tensors on one device).

    Attributes:
        uv: ``(K, T, N, 2)`` observations, image units.
        weight: ``(K, T, N)`` confidences (0: missing).
        points: ``(T, N, 3)`` points, world, metres.
        prior_points: ``(T, N, 3)`` where the point prior pulls (the network's body), metres.
        cam_rot: ``(K, 3, 3)`` world-from-camera rotations.
        cam_pos: ``(K, 3)`` camera centres, metres.
        focal: ``(K,)`` focal lengths, image units.
        lengths: ``(B,)`` rigid bone lengths, metres.
        prior_lengths: ``(B,)`` where the bone prior pulls, metres.
        prior_focal: ``(K,)`` where the focal prior pulls, image units.
        pairs: ``(P, 3)`` long: child point, parent point, bone (index into ``lengths``).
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
        free_cameras: the cameras, focal lengths and bones move (else only the points: a triangulation).
        free_focal: the focal lengths move (with ``free_cameras``).
        stages: robust scales, geometric from ``robust_start`` to ``robust_end``.
        iterations: Levenberg-Marquardt steps per stage.
    """

    noise: float
    robust_start: float
    robust_end: float
    rigid_sigma: float
    point_sigma: float
    bone_sigma: float
    focal_sigma: float
    free_cameras: bool = True
    free_focal: bool = True
    stages: int = 8
    iterations: int = 4

    def __post_init__(self) -> None:
        if min(self.noise, self.robust_start, self.robust_end, self.rigid_sigma, self.point_sigma, self.bone_sigma,
               self.focal_sigma) <= 0:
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
    in_cam = world_to_camera(problem.points[None], problem.cam_rot[:, None], problem.cam_pos[:, None])
    uv = project(in_cam, problem.focal[:, None])
    return in_cam, uv, uv - problem.uv


def _rigid(problem: BundleProblem) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per frame and pair: child-minus-parent vectors ``(T, P, 3)``, distances and bone lengths ``(T, P)``."""
    child, parent, bone = problem.pairs.unbind(-1)
    span = problem.points[:, child] - problem.points[:, parent]
    return span, span.norm(dim=-1), problem.lengths[bone].expand(span.shape[:2])


def _log_ratio(value: torch.Tensor, prior: torch.Tensor) -> torch.Tensor:
    return torch.log(value / prior)


def geman_mcclure(squared: torch.Tensor, scale: float) -> torch.Tensor:
    """Robust ``rho(e) = e^2 s^2 / (e^2 + s^2)`` of squared residuals ``e^2`` (``~e^2`` for small ``e``)."""
    s2 = scale * scale
    return squared * s2 / (squared + s2)


def cost(problem: BundleProblem, settings: BundleSettings, robust: float) -> torch.Tensor:
    """The objective (a scalar): robust reprojection plus rigid bones plus priors."""
    _, _, residual = _reprojection(problem)
    total = (problem.weight * geman_mcclure((residual**2).sum(-1), robust)).sum() / settings.noise**2
    _, distance, length = _rigid(problem)
    total = total + (((distance - length) / settings.rigid_sigma) ** 2).sum()
    total = total + (((problem.points - problem.prior_points) / settings.point_sigma) ** 2).sum()
    bones = _log_ratio(problem.lengths, problem.prior_lengths)
    total = total + (((bones - bones.mean()) / settings.bone_sigma) ** 2).sum()
    return total + ((_log_ratio(problem.focal, problem.prior_focal) / settings.focal_sigma) ** 2).sum()


def _normal_equations(problem: BundleProblem, settings: BundleSettings, robust: float):
    """Gauss-Newton normal equations of the IRLS-weighted objective at the current values.

    Returns:
        ``Hpp (T, 3N, 3N), Hpg (T, 3N, G), Hgg (G, G), gp (T, 3N), gg (G,)`` with
        ``G = 7 K + B`` globals (per camera: rotation, centre, log focal; then the log bone lengths).
    """
    views, frames, points = problem.weight.shape
    bones = problem.lengths.shape[0]
    dtype, device = problem.points.dtype, problem.points.device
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
    d_proj = d_proj * (f / depth[..., None, None])  # (K, T, N, 2, 3)
    rot_t = problem.cam_rot.transpose(-1, -2)[:, None, None]
    j_point = d_proj @ rot_t  # (K, T, N, 2, 3)
    j_rot = d_proj @ cross_matrix(in_cam)  # R exp([d]) -> X_cam moves by [X_cam]_x d
    j_cam = torch.cat([j_rot, -j_point, uv[..., None]], dim=-1)  # (K, T, N, 2, 7)
    wj_point = weight[..., None, None] * j_point
    wj_cam = weight[..., None, None] * j_cam
    # Points block: per point the sum over views, placed on the diagonal of the frame's block.
    diag = (wj_point.transpose(-1, -2) @ j_point).sum(0)  # (T, N, 3, 3)
    eye_n = torch.eye(points, dtype=dtype, device=device)
    hpp = torch.einsum("ab,taij->taibj", eye_n, diag)  # (T, N, 3, N, 3)
    gp = (wj_point.transpose(-1, -2) @ residual[..., None])[..., 0].sum(0)  # (T, N, 3)
    # Points-cameras block and the cameras' own.
    hpc = torch.einsum("ktnai,ktnaj->tnikj", wj_point, j_cam)  # (T, N, 3, K, 7)
    hcc = torch.einsum("ktnai,ktnaj->kij", wj_cam, j_cam)  # (K, 7, 7)
    gc = torch.einsum("ktnai,ktna->ki", wj_cam, residual)  # (K, 7)
    # Rigid bones: e = (|p_c - p_p| - L_b) / sigma.
    span, distance, length = _rigid(problem)
    child, parent, bone = problem.pairs.unbind(-1)
    unit = span / distance.clamp_min(1e-9)[..., None] / settings.rigid_sigma  # de/dp_child
    error = (distance - length) / settings.rigid_sigma
    incidence = torch.zeros(len(problem.pairs), points, dtype=dtype, device=device)
    incidence[torch.arange(len(problem.pairs)), child] = 1.0
    incidence[torch.arange(len(problem.pairs)), parent] = -1.0
    hpp = hpp + torch.einsum("pa,pb,tpi,tpj->taibj", incidence, incidence, unit, unit)
    gp = gp + torch.einsum("pa,tpi,tp->tai", incidence, unit, error)
    # de/d(log L_b) = -L_b / sigma (the geometric mean's direction is fixed by a ridge below).
    j_bone = torch.zeros(frames, len(problem.pairs), bones, dtype=dtype, device=device)
    j_bone[:, torch.arange(len(problem.pairs)), bone] = -length / settings.rigid_sigma
    hpb = torch.einsum("pa,tpi,tpb->taib", incidence, unit, j_bone)  # (T, N, 3, B)
    hbb = torch.einsum("tpa,tpb->ab", j_bone, j_bone)
    gb = torch.einsum("tpb,tp->b", j_bone, error)
    # Priors.
    hpp = hpp.reshape(frames, 3 * points, 3 * points)
    hpp = hpp + torch.eye(3 * points, dtype=dtype, device=device) / settings.point_sigma**2
    gp = gp.reshape(frames, 3 * points) + (problem.points - problem.prior_points).reshape(frames, -1) / settings.point_sigma**2
    centred = torch.eye(bones, dtype=dtype, device=device) - 1.0 / bones
    log_bones = _log_ratio(problem.lengths, problem.prior_lengths)
    # The geometric mean of the lengths stays the prior's (a stiff ridge; the step is projected too).
    hbb = hbb + centred / settings.bone_sigma**2 + _MEAN_RIDGE * torch.ones(bones, bones, dtype=dtype, device=device)
    gb = gb + centred @ log_bones / settings.bone_sigma**2 + _MEAN_RIDGE * log_bones.sum()
    log_focal = _log_ratio(problem.focal, problem.prior_focal)
    hcc[:, 6, 6] += 1.0 / settings.focal_sigma**2
    gc[:, 6] += log_focal / settings.focal_sigma**2
    globals_ = views * CAMERA_PARAMETERS + bones
    hpg = torch.cat([hpc.reshape(frames, 3 * points, views * CAMERA_PARAMETERS),
                     hpb.reshape(frames, 3 * points, bones)], dim=-1)
    hgg = torch.zeros(globals_, globals_, dtype=dtype, device=device)
    hgg[: views * CAMERA_PARAMETERS, : views * CAMERA_PARAMETERS] = torch.block_diag(*hcc)
    hgg[views * CAMERA_PARAMETERS:, views * CAMERA_PARAMETERS:] = hbb
    gg = torch.cat([gc.reshape(-1), gb])
    return hpp, hpg, hgg, gp, gg


def _frozen(problem: BundleProblem, settings: BundleSettings) -> torch.Tensor:
    """``(G,)`` bool: the globals held fixed."""
    views = problem.cam_rot.shape[0]
    frozen = torch.zeros(views * CAMERA_PARAMETERS + problem.lengths.shape[0], dtype=torch.bool, device=problem.points.device)
    if not settings.free_cameras:
        frozen[:] = True
    elif not settings.free_focal:
        frozen[6: views * CAMERA_PARAMETERS: CAMERA_PARAMETERS] = True
    return frozen


def _step(problem: BundleProblem, settings: BundleSettings, equations, damping: float) -> BundleProblem:
    """The problem moved by one damped Gauss-Newton step (Schur complement on the points)."""
    hpp, hpg, hgg, gp, gg = equations
    frames, size = gp.shape
    views = problem.cam_rot.shape[0]
    frozen = _frozen(problem, settings)
    hpp = hpp + damping * torch.diag_embed(torch.diagonal(hpp, dim1=-2, dim2=-1) + 1e-9)
    chol = torch.linalg.cholesky(hpp)
    y = torch.cholesky_solve(gp[..., None], chol)[..., 0]  # Hpp^-1 gp
    if bool(frozen.all()):
        delta_points = -y
        delta_globals = torch.zeros_like(gg)
    else:
        free = ~frozen
        hpg = hpg[..., free]
        a = hgg[free][:, free]
        a = a + damping * torch.diag(torch.diagonal(a) + 1e-9)
        z = torch.cholesky_solve(hpg, chol)  # Hpp^-1 Hpg
        schur = a - torch.einsum("tpi,tpj->ij", hpg, z)
        rhs = gg[free] - torch.einsum("tpi,tp->i", hpg, y)
        delta_globals = torch.zeros_like(gg)
        delta_globals[free] = -torch.linalg.solve(schur, rhs)
        delta_points = -y - torch.einsum("tpi,i->tp", z, delta_globals[free])
    cams = delta_globals[: views * CAMERA_PARAMETERS].reshape(views, CAMERA_PARAMETERS)
    bone_step = delta_globals[views * CAMERA_PARAMETERS:]
    return replace(
        problem,
        points=problem.points + delta_points.reshape(frames, size // 3, 3),
        cam_rot=problem.cam_rot @ rotvec_to_matrix(cams[:, :3]),
        cam_pos=problem.cam_pos + cams[:, 3:6],
        focal=problem.focal * torch.exp(cams[:, 6]),
        lengths=problem.lengths * torch.exp(bone_step - bone_step.mean()),
    )


def adjust(problem: BundleProblem, settings: BundleSettings, deadline: float | None = None) -> BundleProblem:
    """Minimise :func:`cost` by Levenberg-Marquardt, stage by stage over :func:`robust_scales`.

    Returns:
        the problem with the solved points, cameras, focal lengths and bone lengths (the data and
        priors unchanged).  With ``deadline`` (a :func:`time.perf_counter` value) it stops early.
    """
    damping = 1e-3
    for robust in robust_scales(settings):
        current = cost(problem, settings, robust)
        for _ in range(settings.iterations):
            if deadline is not None and time.perf_counter() > deadline:
                return problem
            equations = _normal_equations(problem, settings, robust)
            for _attempt in range(8):
                candidate = _step(problem, settings, equations, damping)
                value = cost(candidate, settings, robust)
                if bool(torch.isfinite(value)) and value < current:
                    problem, current = candidate, value
                    damping = max(damping / 3.0, 1e-7)
                    break
                damping *= 4.0
            else:
                break
    return problem


def point_information(problem: BundleProblem, settings: BundleSettings, robust: float) -> torch.Tensor:
    """``(T, N, 3, 3)`` each point's information matrix from its own residuals (reprojection, the
    point prior and the rigid bones' diagonal part) at the current values: the inverse of its
    Gaussian uncertainty, metres^-2."""
    hpp = _normal_equations(problem, settings, robust)[0]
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
    out = np.empty_like(points)
    for n in range(count):
        data = sparse.block_diag(list(information[:, n]), format="csc")
        rhs = (information[:, n] @ points[:, n, :, None])[..., 0].reshape(-1)
        out[:, n] = sparse_linalg.spsolve((data + smoothness).tocsc(), rhs).reshape(frames, 3)
    return out
