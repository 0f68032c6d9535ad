import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from flex2anim import rotations as R

ORDERS = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX", "xyz", "zxy", "yzx", "XYX", "zyz"]


@pytest.fixture
def rots():
    return Rotation.random(64, random_state=0)


def test_quat_matrix_against_scipy(rots):
    q = R.matrix_to_quat(rots.as_matrix())
    ref = rots.as_quat()
    ref = np.where(ref[:, 3:] < 0, -ref, ref)
    np.testing.assert_allclose(q, ref, atol=1e-6)
    np.testing.assert_allclose(R.quat_to_matrix(ref), rots.as_matrix(), atol=1e-6)


@pytest.mark.parametrize("order", ORDERS)
def test_euler_against_scipy(rots, order):
    angles = rots.as_euler(order)
    np.testing.assert_allclose(R.euler_to_matrix(angles, order), rots.as_matrix(), atol=1e-6)
    back = R.matrix_to_euler(rots.as_matrix(), order)
    np.testing.assert_allclose(Rotation.from_euler(order, back).as_matrix(), rots.as_matrix(), atol=1e-6)
    np.testing.assert_allclose(R.euler_to_quat(np.degrees(angles), order, degrees=True),
                               R.matrix_to_quat(rots.as_matrix()), atol=1e-6)


def test_sixd_round_trip_and_gram_schmidt(rots):
    m = rots.as_matrix()
    np.testing.assert_allclose(R.sixd_to_matrix(R.matrix_to_sixd(m)), m, atol=1e-9)
    noisy = R.matrix_to_sixd(m) * 3.0 + 0.01
    out = R.sixd_to_matrix(noisy)
    np.testing.assert_allclose(out @ np.swapaxes(out, -1, -2), np.broadcast_to(np.eye(3), out.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(out), 1.0, atol=1e-9)


def test_torch_dtypes_and_gradients(rots):
    for dtype in (torch.float32, torch.float64):
        x = torch.tensor(R.matrix_to_sixd(rots.as_matrix()), dtype=dtype, requires_grad=True)
        q = R.sixd_to_quat(x)
        assert q.dtype == dtype
        q.sum().backward()
        assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0


def test_quat_multiply_matches_scipy(rots):
    a, b = rots[:32], rots[32:]
    np.testing.assert_allclose(R.quat_to_matrix(R.quat_multiply(a.as_quat(), b.as_quat())),
                               (a * b).as_matrix(), atol=1e-6)


def test_make_continuous_keeps_rotations():
    q = Rotation.random(50, random_state=1).as_quat()
    q[::3] *= -1
    c = R.quat_make_continuous(q, dim=0)
    dots = np.sum(c[1:] * c[:-1], -1)
    assert np.all(dots >= -1e-12)
    np.testing.assert_allclose(R.quat_to_matrix(c), R.quat_to_matrix(q), atol=1e-9)


def test_rotation_between():
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=(20, 3)), rng.normal(size=(20, 3))
    m = R.rotation_between(a, b)
    out = np.einsum("nij,nj->ni", m, a / np.linalg.norm(a, axis=1, keepdims=True))
    np.testing.assert_allclose(out, b / np.linalg.norm(b, axis=1, keepdims=True), atol=1e-9)
    flip = R.rotation_between(np.array([0.0, 1.0, 0.0]), np.array([0.0, -1.0, 0.0]))
    np.testing.assert_allclose(flip @ [0, 1, 0], [0, -1, 0], atol=1e-9)
    np.testing.assert_allclose(R.rotation_between(np.array([1.0, 0, 0]), np.array([2.0, 0, 0])), np.eye(3), atol=1e-12)


@pytest.mark.parametrize("bad", [np.zeros((3, 5)), np.zeros(4)])
def test_bad_shapes_raise(bad):
    with pytest.raises(ValueError):
        R.sixd_to_matrix(bad)


def test_bad_euler_order():
    with pytest.raises(ValueError):
        R.euler_to_matrix(np.zeros(3), "XxY")
    with pytest.raises(ValueError):
        R.euler_to_matrix(np.zeros(3), "XXY")


@pytest.mark.parametrize("order", ["ZXY", "xyz", "YZX"])
def test_torch_and_numpy_paths_agree(rots, order):
    m = rots.as_matrix()
    tm = torch.tensor(m)
    q = rots.as_quat()
    e = rots.as_euler(order)
    pairs = [
        (R.matrix_to_quat(m), R.matrix_to_quat(tm)),
        (R.quat_to_matrix(q), R.quat_to_matrix(torch.tensor(q))),
        (R.euler_to_matrix(e, order), R.euler_to_matrix(torch.tensor(e), order)),
        (R.matrix_to_euler(m, order), R.matrix_to_euler(tm, order)),
        (R.sixd_to_matrix(R.matrix_to_sixd(m)), R.sixd_to_matrix(R.matrix_to_sixd(tm))),
        (R.quat_multiply(q, q[::-1].copy()), R.quat_multiply(torch.tensor(q), torch.tensor(q[::-1].copy()))),
    ]
    for array, tensor in pairs:
        assert isinstance(array, np.ndarray) and isinstance(tensor, torch.Tensor)
        np.testing.assert_allclose(array, tensor.numpy(), atol=1e-6)
    assert R.matrix_to_quat(m.astype(np.float32)).dtype == np.float32


def test_small_matrix_to_rotvec_inverts_rotvec_to_matrix() -> None:
    from flex2anim.rotations import rotvec_to_matrix, small_matrix_to_rotvec

    rotvecs = np.random.default_rng(4).normal(0.0, 0.8, (50, 3))
    rotvecs[0] = 0.0
    rotvecs[1] = [1e-8, 0.0, -2e-8]
    matrices = Rotation.from_rotvec(rotvecs).as_matrix()
    np.testing.assert_allclose(small_matrix_to_rotvec(matrices), rotvecs, atol=1e-9)
    back = small_matrix_to_rotvec(rotvec_to_matrix(torch.as_tensor(rotvecs)))
    np.testing.assert_allclose(back.numpy(), rotvecs, atol=1e-9)


def test_inverse_right_jacobian_is_the_first_order_change_of_the_log() -> None:
    from flex2anim.rotations import rotvec_to_inverse_right_jacobian

    rng = np.random.default_rng(5)
    for w in (np.zeros(3), np.array([1e-5, 0.0, 0.0]), rng.normal(0.0, 0.7, 3)):
        step = 1e-6 * rng.normal(size=3)
        moved = (Rotation.from_rotvec(w) * Rotation.from_rotvec(step)).as_rotvec()
        np.testing.assert_allclose(moved - w, rotvec_to_inverse_right_jacobian(w) @ step, atol=1e-11)


def test_nearest_rotation_projects_onto_rotations(rots):
    """A rotation is its own nearest; a perturbed, scaled one comes back a rotation near it (the
    orthogonal polar factor); a reflection gives a rotation, not itself; numpy and torch agree."""
    exact = rots.as_matrix()
    np.testing.assert_allclose(R.nearest_rotation(exact), exact, atol=1e-12)
    noisy = 2.0 * exact + 0.01 * np.random.default_rng(0).normal(size=exact.shape)
    nearest = R.nearest_rotation(noisy)
    np.testing.assert_allclose(nearest @ np.swapaxes(nearest, -1, -2), np.broadcast_to(np.eye(3), exact.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(nearest), 1.0, atol=1e-12)
    assert R.rotation_angle_deg(nearest, exact).max() < 1.0
    reflected = exact * np.array([1.0, 1.0, -1.0])
    assert np.allclose(np.linalg.det(R.nearest_rotation(reflected)), 1.0)
    from_torch = R.nearest_rotation(torch.as_tensor(noisy))
    assert isinstance(from_torch, torch.Tensor)
    np.testing.assert_allclose(from_torch.numpy(), nearest, atol=1e-12)
    with pytest.raises(ValueError, match="matrices must have shape"):
        R.nearest_rotation(np.eye(4))
