"""Rotation conversions, batch-first, for torch tensors (differentiable) and numpy arrays.

Conventions
-----------
* Rotation matrices ``(..., 3, 3)`` act on column vectors: ``v_world = R @ v_local``.
* Quaternions are ``(..., 4)`` in **XYZW** order (scalar last), as scipy and glTF use.
* The 6D representation (Zhou et al., CVPR 2019) is ``(..., 6)``: the first two *columns*
  of the matrix, ``[R[:, 0], R[:, 1]]`` concatenated; decoding uses Gram-Schmidt.
* Euler orders follow scipy: upper case (``"ZXY"``) are intrinsic rotations, lower case
  (``"zxy"``) extrinsic.  A BVH channel list ``Zrotation Xrotation Yrotation`` is intrinsic
  ``"ZXY"``, i.e. ``R = Rz @ Rx @ Ry``.  Angles in radians unless ``degrees=True``.

Every function takes a numpy array or a torch tensor and returns the same kind, with the
same dtype (float32 or float64) and device.  numpy arrays are converted with scipy's
``Rotation``; torch tensors with roma (imported on first use: it loads ``torch._dynamo``, which
would add about a second to every command's start-up) or plain torch where that is simplest.
"""

from __future__ import annotations

import warnings
from functools import wraps
from typing import TYPE_CHECKING, Any, Callable, TypeVar

import numpy as np
from scipy.spatial.transform import Rotation

from flex2anim.arrays import is_tensor

if TYPE_CHECKING:  # torch is imported on first use, so that numpy-only callers start fast
    import torch

Array = TypeVar("Array", np.ndarray, "torch.Tensor")

_EULER_LETTERS = set("XYZ")


def _roma():
    import roma

    return roma


def _scipy(array: np.ndarray, shape: tuple[int, ...], convert: Callable[[np.ndarray], np.ndarray], out_shape: tuple[int, ...]) -> np.ndarray:
    """Apply a scipy conversion to ``(..., *shape)`` as a flat batch, keeping the dtype."""
    batch = array.shape[: array.ndim - len(shape)]
    flat = np.asarray(array, dtype=np.float64).reshape((-1,) + shape)
    if flat.size == 0:
        return np.zeros(batch + out_shape, dtype=array.dtype)
    return convert(flat).reshape(batch + out_shape).astype(array.dtype, copy=False)


def _as_float_array(x) -> np.ndarray:
    array = np.asarray(x)
    return array if array.dtype in (np.float32, np.float64) else array.astype(np.float64)


def _numpy_compatible(func: Callable[..., torch.Tensor]) -> Callable[..., Array]:
    """Let a torch implementation also accept and return numpy arrays."""

    @wraps(func)
    def wrapper(x: Any, *args: Any, **kwargs: Any) -> Any:
        if is_tensor(x):
            return func(x, *args, **kwargs)
        import torch

        array = np.asarray(x)
        if array.dtype not in (np.float32, np.float64):
            array = array.astype(np.float64)
        return func(torch.from_numpy(np.ascontiguousarray(array)), *args, **kwargs).numpy()

    return wrapper


def _check_last(x: torch.Tensor | np.ndarray, shape: tuple[int, ...], name: str) -> None:
    if x.ndim < len(shape) or tuple(x.shape[x.ndim - len(shape):]) != shape:
        raise ValueError(f"{name} must have shape (..., {', '.join(map(str, shape))}), got {tuple(x.shape)}")


def _check_order(order: str) -> str:
    if len(order) != 3 or not (order.isupper() or order.islower()) or set(order.upper()) - _EULER_LETTERS:
        raise ValueError(f"Euler order must be 3 letters of XYZ, all upper (intrinsic) or lower (extrinsic) case, got {order!r}")
    if order[0].upper() == order[1].upper() or order[1].upper() == order[2].upper():
        raise ValueError(f"Euler order {order!r} repeats an axis in consecutive positions")
    return order


@_numpy_compatible
def sixd_to_matrix(sixd: torch.Tensor) -> torch.Tensor:
    """``(..., 6)`` 6D (two matrix columns) to ``(..., 3, 3)`` rotation matrices (Gram-Schmidt)."""
    import torch

    _check_last(sixd, (6,), "sixd")
    first = sixd[..., :3] / sixd[..., :3].norm(dim=-1, keepdim=True).clamp_min(1e-12)
    second = sixd[..., 3:] - (first * sixd[..., 3:]).sum(-1, keepdim=True) * first
    second = second / second.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return torch.stack([first, second, torch.cross(first, second, dim=-1)], dim=-1)


@_numpy_compatible
def matrix_to_sixd(matrix: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)`` rotation matrices to ``(..., 6)``: first column, then second column."""
    import torch

    _check_last(matrix, (3, 3), "matrix")
    return torch.cat([matrix[..., :, 0], matrix[..., :, 1]], dim=-1)


def matrix_to_quat(matrix: Array) -> Array:
    """``(..., 3, 3)`` rotation matrices to ``(..., 4)`` unit quaternions XYZW with ``w >= 0``."""
    if is_tensor(matrix):
        import torch

        _check_last(matrix, (3, 3), "matrix")
        quat = _roma().rotmat_to_unitquat(matrix)
        return torch.where(quat[..., 3:] < 0, -quat, quat)
    matrix = _as_float_array(matrix)
    _check_last(matrix, (3, 3), "matrix")
    quat = _scipy(matrix, (3, 3), lambda m: Rotation.from_matrix(m).as_quat(), (4,))
    return np.where(quat[..., 3:] < 0, -quat, quat)


def quat_to_matrix(quat: Array) -> Array:
    """``(..., 4)`` quaternions XYZW (normalised here) to ``(..., 3, 3)`` rotation matrices."""
    if is_tensor(quat):
        _check_last(quat, (4,), "quat")
        return _roma().unitquat_to_rotmat(quat / quat.norm(dim=-1, keepdim=True))
    quat = _as_float_array(quat)
    _check_last(quat, (4,), "quat")
    return _scipy(quat, (4,), lambda q: Rotation.from_quat(q).as_matrix(), (3, 3))


def euler_to_matrix(angles: Array, order: str, degrees: bool = False) -> Array:
    """``(..., 3)`` Euler angles, one per letter of ``order``, to ``(..., 3, 3)`` matrices."""
    _check_order(order)
    if is_tensor(angles):
        _check_last(angles, (3,), "angles")
        # roma follows scipy: upper case intrinsic, lower case extrinsic.
        return _roma().euler_to_rotmat(order, angles, degrees=degrees)
    angles = _as_float_array(angles)
    _check_last(angles, (3,), "angles")
    return _scipy(angles, (3,), lambda a: Rotation.from_euler(order, a, degrees=degrees).as_matrix(), (3, 3))


def matrix_to_euler(matrix: Array, order: str, degrees: bool = False) -> Array:
    """``(..., 3, 3)`` matrices to ``(..., 3)`` Euler angles (scipy's ranges; see module doc).

    At gimbal lock the third angle is set to zero (scipy's choice, without its warning).
    """
    _check_order(order)
    if is_tensor(matrix):
        _check_last(matrix, (3, 3), "matrix")
        return _roma().rotmat_to_euler(order, matrix, degrees=degrees)
    matrix = _as_float_array(matrix)
    _check_last(matrix, (3, 3), "matrix")

    def convert(m: np.ndarray) -> np.ndarray:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            return Rotation.from_matrix(m).as_euler(order, degrees=degrees)

    return _scipy(matrix, (3, 3), convert, (3,))


def quat_to_euler(quat: Array, order: str, degrees: bool = False) -> Array:
    """``(..., 4)`` quaternions XYZW to ``(..., 3)`` Euler angles."""
    return matrix_to_euler(quat_to_matrix(quat), order, degrees=degrees)


def euler_to_quat(angles: Array, order: str, degrees: bool = False) -> Array:
    """``(..., 3)`` Euler angles to ``(..., 4)`` unit quaternions XYZW with ``w >= 0``."""
    return matrix_to_quat(euler_to_matrix(angles, order, degrees=degrees))


def sixd_to_quat(sixd: Array) -> Array:
    """``(..., 6)`` 6D to ``(..., 4)`` unit quaternions XYZW."""
    return matrix_to_quat(sixd_to_matrix(sixd))


def quat_to_sixd(quat: Array) -> Array:
    """``(..., 4)`` quaternions XYZW to ``(..., 6)`` 6D."""
    return matrix_to_sixd(quat_to_matrix(quat))


@_numpy_compatible
def quat_multiply(p: torch.Tensor, q: torch.Tensor | np.ndarray) -> torch.Tensor:
    """Hamilton product ``p * q`` of ``(..., 4)`` XYZW quaternions (rotation ``q`` first)."""
    import torch

    q = torch.as_tensor(q, dtype=p.dtype, device=p.device)
    _check_last(p, (4,), "p")
    _check_last(q, (4,), "q")
    p, q = torch.broadcast_tensors(p, q)
    pv, pw, qv, qw = p[..., :3], p[..., 3:], q[..., :3], q[..., 3:]
    vector = pw * qv + qw * pv + torch.cross(pv, qv, dim=-1)
    return torch.cat([vector, pw * qw - (pv * qv).sum(-1, keepdim=True)], dim=-1)


@_numpy_compatible
def quat_conjugate(quat: torch.Tensor) -> torch.Tensor:
    """Conjugate (the inverse of a unit quaternion) of ``(..., 4)`` XYZW quaternions."""
    import torch

    _check_last(quat, (4,), "quat")
    return torch.cat([-quat[..., :3], quat[..., 3:]], dim=-1)


@_numpy_compatible
def quat_make_continuous(quat: torch.Tensor, dim: int = 0) -> torch.Tensor:
    """Flip quaternion signs along ``dim`` (time) so consecutive ones lie in one hemisphere.

    ``(..., 4)`` XYZW in, same shape out; the rotations are unchanged.
    """
    import torch

    _check_last(quat, (4,), "quat")
    if dim < 0:
        dim += quat.dim()
    if dim >= quat.dim() - 1:
        raise ValueError("dim must index a batch axis, not the quaternion axis")
    moved = quat.movedim(dim, 0)
    dots = (moved[1:] * moved[:-1]).sum(-1, keepdim=True)
    signs = torch.cat([torch.ones_like(moved[:1, ..., :1]), torch.where(dots < 0, -1.0, 1.0).to(quat.dtype)])
    return (moved * torch.cumprod(signs, dim=0)).movedim(0, dim)


@_numpy_compatible
def rotation_between(a: torch.Tensor, b: torch.Tensor | np.ndarray) -> torch.Tensor:
    """The smallest rotation matrix ``(..., 3, 3)`` taking direction ``a`` to ``b`` (``(..., 3)``).

    Anti-parallel directions rotate by pi about an axis perpendicular to ``a``.
    """
    import torch

    b = torch.as_tensor(b, dtype=a.dtype, device=a.device)
    _check_last(a, (3,), "a")
    _check_last(b, (3,), "b")
    a, b = torch.broadcast_tensors(a, b)
    a = a / a.norm(dim=-1, keepdim=True)
    b = b / b.norm(dim=-1, keepdim=True)
    axis = torch.cross(a, b, dim=-1)
    sin = axis.norm(dim=-1, keepdim=True)
    cos = (a * b).sum(-1, keepdim=True)
    # A perpendicular fallback axis for the anti-parallel case.
    helper = torch.where(a[..., :1].abs() < 0.9, torch.tensor([1.0, 0.0, 0.0], dtype=a.dtype, device=a.device),
                         torch.tensor([0.0, 1.0, 0.0], dtype=a.dtype, device=a.device))
    fallback = torch.cross(a, helper, dim=-1)
    fallback = fallback / fallback.norm(dim=-1, keepdim=True)
    degenerate = sin < 1e-9
    unit_axis = torch.where(degenerate, fallback, axis / sin.clamp_min(1e-12))
    angle = torch.atan2(sin, cos)
    angle = torch.where(degenerate & (cos > 0), torch.zeros_like(angle), angle)
    # Rodrigues: R = I + sin(t) K + (1 - cos(t)) K^2 with K the cross-product matrix of the axis.
    k = cross_matrix(unit_axis)
    eye = torch.eye(3, dtype=a.dtype, device=a.device)
    return eye + torch.sin(angle)[..., None] * k + (1 - torch.cos(angle))[..., None] * (k @ k)


def cross_matrix(vectors: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)`` cross-product matrices ``[v]_x`` of ``(..., 3)`` vectors: ``[v]_x w = v x w``."""
    import torch

    _check_last(vectors, (3,), "vectors")
    x, y, z = vectors.unbind(-1)
    zero = torch.zeros_like(x)
    return torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(vectors.shape[:-1] + (3, 3))


def rotvec_to_matrix(rotvec: torch.Tensor) -> torch.Tensor:
    """``(..., 3)`` axis-angle vectors (radians) to ``(..., 3, 3)`` rotation matrices (Rodrigues;
    exact and differentiable at 0, where :func:`roma.rotvec_to_rotmat` is not twice differentiable)."""
    import torch

    _check_last(rotvec, (3,), "rotvec")
    x, y, z = rotvec.unbind(-1)
    angle2 = x * x + y * y + z * z
    small = angle2 < 1e-8
    angle = angle2.clamp_min(1e-16).sqrt()
    # sin(t)/t and (1 - cos t)/t^2 with their Taylor series near 0.
    a = torch.where(small, 1.0 - angle2 / 6.0, torch.sin(angle) / angle)
    b = torch.where(small, 0.5 - angle2 / 24.0, (1.0 - torch.cos(angle)) / angle2.clamp_min(1e-16))
    # I + a [r]_x + b [r]_x^2 with [r]_x^2 = r r^T - t^2 I, written per entry (no 3x3 products:
    # this sits in the refinement's inner loop).
    diagonal = 1.0 - b * angle2
    bx, by, bz = b * x, b * y, b * z
    ax, ay, az = a * x, a * y, a * z
    bxy, bxz, byz = bx * y, bx * z, by * z
    entries = (diagonal + bx * x, bxy - az, bxz + ay, bxy + az, diagonal + by * y, byz - ax, bxz - ay, byz + ax, diagonal + bz * z)
    return torch.stack(entries, dim=-1).reshape(rotvec.shape[:-1] + (3, 3))


@_numpy_compatible
def small_matrix_to_rotvec(matrix: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)`` rotation matrices to ``(..., 3)`` axis-angle vectors, radians (torch,
    differentiable; for rotations well below pi, such as one frame's change of a camera)."""
    import torch

    _check_last(matrix, (3, 3), "matrix")
    # R - R^T = 2 sin(angle) [axis]_x
    skew = torch.stack([matrix[..., 2, 1] - matrix[..., 1, 2], matrix[..., 0, 2] - matrix[..., 2, 0],
                        matrix[..., 1, 0] - matrix[..., 0, 1]], dim=-1)
    sin = skew.norm(dim=-1, keepdim=True) / 2.0
    cos = (torch.diagonal(matrix, dim1=-2, dim2=-1).sum(-1, keepdim=True) - 1.0) / 2.0
    angle = torch.atan2(sin, cos)
    # angle / sin(angle), with its series near 0.
    ratio = torch.where(sin < 1e-6, 1.0 + angle * angle / 6.0, angle / sin.clamp_min(1e-12))
    return skew * ratio / 2.0


def rotvec_to_inverse_right_jacobian(rotvec: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` inverse right Jacobians of SO(3) at ``(..., 3)`` axis-angle vectors (numpy):
    ``log(exp([w]_x) exp([e]_x)) = w + J_r^-1(w) e`` to first order in ``e``."""
    angle2 = (rotvec * rotvec).sum(-1)[..., None, None]
    small = angle2 < 1e-6
    angle = np.sqrt(np.where(small, 1.0, angle2))
    coefficient = np.where(small, 1.0 / 12.0 + angle2 / 720.0,
                           1.0 / angle**2 - (1.0 + np.cos(angle)) / (2.0 * angle * np.sin(angle)))
    x, y, z = np.moveaxis(rotvec, -1, 0)
    zero = np.zeros_like(x)
    skew = np.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=-1).reshape(rotvec.shape + (3,))
    return np.eye(3) + 0.5 * skew + coefficient * (skew @ skew)


def rotation_angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(...)`` geodesic angle in degrees between rotation matrices ``a`` and ``b`` ``(..., 3, 3)`` (numpy)."""
    rel = np.swapaxes(a, -1, -2) @ b
    cos = (np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0
    skew = np.stack([rel[..., 2, 1] - rel[..., 1, 2], rel[..., 0, 2] - rel[..., 2, 0], rel[..., 1, 0] - rel[..., 0, 1]], -1)
    return np.degrees(np.arctan2(np.linalg.norm(skew, axis=-1) / 2.0, cos))


def nearest_rotation(matrices: Array) -> Array:
    """``(..., 3, 3)`` the rotation nearest to each ``(..., 3, 3)`` matrix in the Frobenius norm:
    ``U diag(1, 1, det(U V^T)) V^T`` of its SVD ``U S V^T`` (reflections excluded; what rotation
    averaging, Kabsch fits and the re-orthonormalisation of blended rotations need).

    numpy in, numpy out (numpy's SVD); a tensor in, a tensor out (torch's, differentiable).
    """
    if is_tensor(matrices):
        import torch

        _check_last(matrices, (3, 3), "matrices")
        u, _, vt = torch.linalg.svd(matrices)
        d = torch.sign(torch.linalg.det(u @ vt))
        return torch.cat([u[..., :2], u[..., 2:] * d[..., None, None]], dim=-1) @ vt
    matrices = _as_float_array(matrices)
    _check_last(matrices, (3, 3), "matrices")
    u, _, vt = np.linalg.svd(matrices)
    u[..., :, -1] *= np.sign(np.linalg.det(u @ vt))[..., None]
    return u @ vt


def procrustes_align(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Similarity transform (scale, rotation, translation) of each ``pred`` pose onto ``gt``.

    Least squares over the finite points of each pose (Umeyama).  Reflections are excluded.

    Args:
        pred, gt: ``(..., P, 3)``; the alignment is per leading index (per frame).

    Returns:
        ``(..., P, 3)`` aligned ``pred`` (NaN where a point of ``pred`` or ``gt`` is missing).
    """
    pred, gt = np.asarray(pred, dtype=np.float64), np.asarray(gt, dtype=np.float64)
    if pred.shape != gt.shape or pred.ndim < 2 or pred.shape[-1] != 3:
        raise ValueError(f"pred and gt must both be (..., P, 3), got {pred.shape} and {gt.shape}")
    valid = np.all(np.isfinite(pred) & np.isfinite(gt), axis=-1, keepdims=True)
    weight = valid.astype(np.float64)
    count = np.maximum(weight.sum(-2, keepdims=True), 1.0)
    p = np.where(valid, pred, 0.0)
    g = np.where(valid, gt, 0.0)
    mu_p = (p * weight).sum(-2, keepdims=True) / count
    mu_g = (g * weight).sum(-2, keepdims=True) / count
    pc = (p - mu_p) * weight
    gc = (g - mu_g) * weight
    cov = np.swapaxes(gc, -1, -2) @ pc  # (..., 3, 3): sum g p^T
    u, s, vt = np.linalg.svd(cov)
    sign = np.sign(np.linalg.det(u @ vt))
    d = np.ones_like(s)
    d[..., 2] = sign
    rot = (u * d[..., None, :]) @ vt
    var_p = (pc**2).sum((-1, -2))
    scale = (s * d).sum(-1) / np.maximum(var_p, 1e-18)
    aligned = scale[..., None, None] * (pc @ np.swapaxes(rot, -1, -2)) + mu_g
    return np.where(valid, aligned, np.nan)
