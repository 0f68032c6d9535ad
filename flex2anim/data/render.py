"""A picture of one training sample: the 3D scene and every view's 2D detections.

Left: the skeleton at one frame in the world (Y up; drawn with the floor horizontal), every
camera's centre, frustum (at that frame) and path over the window.  Right: one panel per view,
the image rectangle with the 2D keypoints of that frame (alpha = confidence; missing joints are
not drawn) and the pelvis track over the window.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from flex2anim.atomic import atomic_write  # noqa: E402
from flex2anim.kinematics import rest_height, skeleton_points  # noqa: E402
from flex2anim.skeleton import INPUT_JOINT_NAMES, POINT_PARENTS, Skeleton  # noqa: E402

_INPUT_BONES = tuple(
    (INPUT_JOINT_NAMES.index(a), INPUT_JOINT_NAMES.index(b))
    for a, b in (
        ("pelvis", "right_hip"), ("right_hip", "right_knee"), ("right_knee", "right_ankle"),
        ("right_ankle", "right_big_toe"), ("pelvis", "left_hip"), ("left_hip", "left_knee"),
        ("left_knee", "left_ankle"), ("left_ankle", "left_big_toe"), ("pelvis", "spine"),
        ("spine", "thorax"), ("thorax", "neck_nose"), ("neck_nose", "head_top"),
        ("thorax", "left_shoulder"), ("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"),
        ("thorax", "right_shoulder"), ("right_shoulder", "right_elbow"), ("right_elbow", "right_wrist"),
    )
)
_LEFT = {i for i, n in enumerate(INPUT_JOINT_NAMES) if n.startswith("left")}


def _plot_xyz(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World (x, y up, z) to matplotlib 3D (x, z, y) so that the floor is horizontal."""
    return points[..., 0], points[..., 2], points[..., 1]


def render_sample(sample: dict[str, np.ndarray], path: str | Path, frame: int | None = None, dpi: int = 72) -> None:
    """Write a PNG of one sample (numpy arrays as made by ``make_sample``).

    Args:
        sample: the sample dict (unbatched, no padded views).
        path: output PNG path (written atomically).
        frame: the frame to draw (default: the middle one).
        dpi: resolution of the 14 x 7 inch figure.
    """
    keypoints = np.asarray(sample["keypoints_px"])
    views, frames = keypoints.shape[:2]
    frame = frames // 2 if frame is None else frame
    if not 0 <= frame < frames:
        raise ValueError(f"frame {frame} outside 0..{frames - 1}")
    skeleton = Skeleton.from_bone_lengths(np.asarray(sample["bone_lengths"], dtype=np.float64))
    world = skeleton_points(skeleton, np.asarray(sample["local_rotations"], dtype=np.float64),
                            np.asarray(sample["root_world"], dtype=np.float64))
    colours = plt.get_cmap("tab10")(np.arange(views) % 10)

    figure = plt.figure(figsize=(14, 7), dpi=dpi, layout="constrained")
    left, right = figure.subfigures(1, 2, width_ratios=[1.0, 1.15])
    _draw_scene(left.add_subplot(projection="3d"), sample, world, frame, colours)
    columns = int(np.ceil(np.sqrt(views)))
    rows = int(np.ceil(views / columns))
    for view in range(views):
        _draw_view(right.add_subplot(rows, columns, view + 1), sample, view, frame, colours[view])
    figure.suptitle(f"frame {frame} of {frames} at {float(sample['fps']):.0f} fps, {views} view(s), "
                    f"body height {rest_height(skeleton):.2f} m", fontsize=11)
    with atomic_write(path, "wb") as handle:
        figure.savefig(handle, format="png", dpi=dpi)
    plt.close(figure)


def _draw_scene(axes, sample: dict[str, np.ndarray], world: np.ndarray, frame: int, colours: np.ndarray) -> None:
    pose = world[frame]
    for child, parent in enumerate(POINT_PARENTS):
        if parent >= 0:
            axes.plot(*_plot_xyz(pose[[parent, child]]), color="black", lw=2)
    axes.plot(*_plot_xyz(world[:, 0]), color="grey", lw=1, ls=":")
    centres = np.asarray(sample["camera_centres"], dtype=np.float64)
    rotations = np.asarray(sample["camera_rotations"], dtype=np.float64)
    size = np.asarray(sample["image_size"], dtype=np.float64)
    focal = np.asarray(sample["focal_px"], dtype=np.float64)
    principal = np.asarray(sample["principal_px"], dtype=np.float64)
    for view, colour in enumerate(colours):
        axes.plot(*_plot_xyz(centres[view]), color=colour, lw=1.5)
        centre, rotation = centres[view, frame], rotations[view, frame]
        corners = np.array([[0, 0], [size[view, 0], 0], size[view], [0, size[view, 1]]]) - principal[view]
        rays = np.concatenate([corners / focal[view, frame], np.ones((4, 1))], axis=1) * 0.8
        tips = centre + rays @ rotation.T
        for tip in tips:
            axes.plot(*_plot_xyz(np.stack([centre, tip])), color=colour, lw=1)
        axes.plot(*_plot_xyz(np.concatenate([tips, tips[:1]])), color=colour, lw=1)
        axes.text(*_plot_xyz(centre), f" {view}", color=colour, fontsize=9)
    everything = np.concatenate([world.reshape(-1, 3), centres.reshape(-1, 3)])
    low, high = everything.min(0), everything.max(0)
    middle, half = (low + high) / 2.0, (high - low).max() / 2.0 + 0.3
    top = high[1] + 0.3
    axes.set_xlim(middle[0] - half, middle[0] + half)
    axes.set_ylim(middle[2] - half, middle[2] + half)
    axes.set_zlim(0.0, top)
    axes.set_box_aspect((2.0 * half, 2.0 * half, top))
    axes.set_xlabel("x (m)")
    axes.set_ylabel("z (m)")
    axes.set_zlabel("y (m)")
    axes.set_title("world: skeleton, cameras (frusta and paths)", fontsize=10)


def _draw_view(axes, sample: dict[str, np.ndarray], view: int, frame: int, colour: np.ndarray) -> None:
    keypoints = np.asarray(sample["keypoints_px"][view], dtype=np.float64)
    width, height = np.asarray(sample["image_size"][view], dtype=np.float64)
    points = keypoints[frame]
    for a, b in _INPUT_BONES:
        alpha = min(points[a, 2], points[b, 2])
        if alpha > 0:
            axes.plot(points[[a, b], 0], points[[a, b], 1], color=colour, alpha=float(alpha), lw=1.5)
    for joint, (x, y, c) in enumerate(points):
        if c > 0:
            axes.scatter([x], [y], s=10, color="tab:red" if joint in _LEFT else "tab:blue", alpha=float(c), lw=0)
    pelvis = keypoints[:, 0]
    seen = pelvis[:, 2] > 0
    axes.plot(pelvis[seen, 0], pelvis[seen, 1], color="grey", lw=0.8, ls=":")
    axes.add_patch(plt.Rectangle((0, 0), width, height, fill=False, color=colour, lw=1.5))
    axes.set_xlim(-0.05 * width, 1.05 * width)
    axes.set_ylim(1.05 * height, -0.05 * height)
    axes.set_aspect("equal")
    axes.set_xticks([])
    axes.set_yticks([])
    missing = 1.0 - (keypoints[..., 2] > 0).mean()
    focal_mm = 36.0 * float(sample["focal_px"][view, frame]) / max(width, height)
    axes.set_title(f"view {view}: {int(width)}x{int(height)}, {focal_mm:.0f} mm, {100 * missing:.0f}% missing",
                   fontsize=8)
