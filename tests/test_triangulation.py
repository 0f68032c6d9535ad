"""Triangulation: the consensus of views against outliers (synthetic cameras, exact answers known)."""

import numpy as np
from scipy.spatial.transform import Rotation

from flex2anim.triangulation import consensus_triangulation, project, projection_matrices, reprojection_errors, triangulate

VIEWS = 4


def _scene(points: int = 6) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Points near the origin, ``VIEWS`` cameras 5 m away looking at it: points, pixels, projections, centres."""
    rng = np.random.default_rng(0)
    truth = rng.normal(0.0, 0.3, (points, 3))
    rotations = Rotation.random(VIEWS, random_state=3).as_matrix()
    centres = -5.0 * rotations[:, :, 2]  # each optical axis (z) through the origin
    projections = projection_matrices(rotations, centres, np.full(VIEWS, 1000.0), np.full((VIEWS, 2), 500.0))
    pixels = np.stack([project(truth, projections[k]) for k in range(VIEWS)])
    return truth, pixels, projections, centres


def test_an_outlier_view_is_left_out() -> None:
    truth, pixels, projections, _ = _scene()
    pixels[1, 2] += [80.0, -30.0]
    points, inliers = consensus_triangulation(pixels, np.ones(pixels.shape[:2]), projections, threshold=3.0)
    np.testing.assert_allclose(points, truth, atol=1e-9)
    assert not inliers[1, 2] and inliers.sum() == inliers.size - 1
    assert np.abs(triangulate(pixels, np.ones(pixels.shape[:2]), projections)[2] - truth[2]).max() > 0.01
    np.testing.assert_allclose(reprojection_errors(points, pixels, projections)[1, 2], np.hypot(80.0, 30.0), rtol=1e-6)


def test_two_equally_large_agreements_are_decided_by_the_expected_point() -> None:
    truth, pixels, projections, centres = _scene()
    weights = np.ones(pixels.shape[:2])
    weights[0] = 0.0  # view 0 sees nothing: three views left
    # View 1 sees point 2 where a wrong point on view 2's ray through it projects: views 1 and 2
    # agree on that wrong point as well as views 2 and 3 agree on the right one.
    wrong = truth[2] + 0.8 * (truth[2] - centres[2]) / np.linalg.norm(truth[2] - centres[2])
    pixels[1, 2] = project(wrong[None], projections[1])[0]
    near_truth, near_wrong = truth + 0.1, truth.copy()
    near_wrong[2] = wrong + 0.1
    right, inliers = consensus_triangulation(pixels, weights, projections, threshold=3.0, expected=near_truth)
    np.testing.assert_allclose(right[2], truth[2], atol=1e-9)
    assert inliers[:, 2].tolist() == [False, False, True, True]
    misled, inliers = consensus_triangulation(pixels, weights, projections, threshold=3.0, expected=near_wrong)
    np.testing.assert_allclose(misled[2], wrong, atol=1e-9)
    assert inliers[:, 2].tolist() == [False, True, True, False]


def test_a_point_one_view_sees_is_missing() -> None:
    truth, pixels, projections, _ = _scene(points=2)
    weights = np.ones(pixels.shape[:2])
    weights[1:, 0] = 0.0
    points, inliers = consensus_triangulation(pixels, weights, projections, threshold=3.0)
    assert np.isnan(points[0]).all() and not inliers[:, 0].any()
    np.testing.assert_allclose(points[1], truth[1], atol=1e-9)
    assert inliers[:, 1].all()


def test_rays_too_near_parallel_leave_a_point_undetermined() -> None:
    """Two cameras 2 cm apart 5 m from the points (rays within 0.3 degrees) fix no depth: with
    ``min_parallax_deg`` the points are NaN; views far apart still triangulate them exactly."""
    truth, pixels, projections, centres = _scene()
    rotation = Rotation.random(random_state=3).as_matrix()[None].repeat(2, axis=0)
    side_by_side = projection_matrices(rotation, centres[:1] + np.array([[0.0, 0.0, 0.0], [0.02, 0.0, 0.0]]),
                                       np.full(2, 1000.0), np.full((2, 2), 500.0))
    near = np.stack([project(truth, side_by_side[k]) for k in range(2)])
    assert np.isfinite(triangulate(near, np.ones(near.shape[:2]), side_by_side)).all()
    assert np.isnan(triangulate(near, np.ones(near.shape[:2]), side_by_side, min_parallax_deg=1.0)).all()
    points = triangulate(pixels, np.ones(pixels.shape[:2]), projections, min_parallax_deg=1.0)
    np.testing.assert_allclose(points, truth, atol=1e-9)
