"""Headless previews of a reconstructed motion (matplotlib Agg): a PNG contact sheet and a GIF/MP4.

Contact sheet (:func:`render_contact_sheet`)
    * one row per view (when keypoints are given): at ``frames`` evenly spaced frames, the view's
      2D input joints (blue; the panel is zoomed on the view's keypoints, the image border grey,
      the image size in the title) and the reconstructed skeleton
      reprojected onto them (red).  The reprojection rotates the world skeleton into the camera
      frame with that view's root rotation (``R_cam_from_world = R_root_cam @ R_root_world^T``)
      and fits a weak perspective (one scale and a 2D shift, least squares over the confident
      joints) of the camera-frame ``x, y`` to the keypoints (:func:`weak_perspective_projection`);
    * a 3D view of the skeleton at those frames in the world (Y up drawn vertical, floor grid at
      ``y = 0``), earlier frames lighter;
    * a timeline of the predicted foot contacts and, with keypoints, each view's mean keypoint
      confidence per frame; dashed lines mark the frames shown above.

Animation (:func:`render_animation`): the 3D view, one image per frame, ``.gif`` (Pillow) or
``.mp4`` (needs ``ffmpeg`` on the PATH).
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402
from mpl_toolkits.mplot3d import Axes3D  # noqa: E402

from flex2anim.atomic import atomic_write  # noqa: E402
from flex2anim.errors import InputError  # noqa: E402
from flex2anim.motion import Motion, camera_frame_points  # noqa: E402
from flex2anim.skeleton import INPUT_INDICES, INPUT_JOINT_NAMES  # noqa: E402

if TYPE_CHECKING:
    from flex2anim.keypoints.clip import KeypointClip

KEYPOINT_COLOUR = "#1f77b4"
SKELETON_COLOUR = "#d62728"
LEFT_COLOUR, RIGHT_COLOUR = "#2ca02c", "#9467bd"
_INPUT_BONES: tuple[tuple[str, str], ...] = (
    ("pelvis", "right_hip"), ("right_hip", "right_knee"), ("right_knee", "right_ankle"), ("right_ankle", "right_big_toe"),
    ("pelvis", "left_hip"), ("left_hip", "left_knee"), ("left_knee", "left_ankle"), ("left_ankle", "left_big_toe"),
    ("pelvis", "spine"), ("spine", "thorax"), ("thorax", "neck_nose"), ("neck_nose", "head_top"),
    ("thorax", "left_shoulder"), ("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"),
    ("thorax", "right_shoulder"), ("right_shoulder", "right_elbow"), ("right_elbow", "right_wrist"),
)
INPUT_BONES: tuple[tuple[int, int], ...] = tuple((INPUT_JOINT_NAMES.index(a), INPUT_JOINT_NAMES.index(b)) for a, b in _INPUT_BONES)
_PANEL_INCHES = 2.3
_DPI = 100
_ANIMATION_DPI = 80
#: Most frames :func:`render_animation` draws by default (a GIF keeps every frame in memory).
MAX_ANIMATION_FRAMES = 300
_EPS = 1e-9
_WINDOW_MARGIN = 0.12


@dataclass(frozen=True)
class ContactSheet:
    """Where a rendered contact sheet's panels lie.

    Attributes:
        path: the PNG written.
        size: ``(width, height)`` in pixels.
        panels: panel name (``"<view>/<frame>"``, ``"3d"``, ``"timeline"``) to its pixel box
            ``(left, top, right, bottom)``, origin at the top-left corner.
    """

    path: Path
    size: tuple[int, int]
    panels: dict[str, tuple[int, int, int, int]]


def weak_perspective_projection(camera_points: np.ndarray, keypoints: np.ndarray) -> np.ndarray:
    """Project camera-frame points onto 2D keypoints with the best scale and shift.

    Args:
        camera_points: ``(..., N, 3)`` points in a camera frame (x right, y down, z forward).
        keypoints: ``(..., N, 3)`` pixel ``x, y`` and confidence ``c`` of the same points.

    Returns:
        ``(..., N, 2)`` pixels ``s * (x, y) + t`` with ``s`` and ``t`` minimising the
        confidence-weighted squared distance to the keypoints; ``NaN`` where no joint is confident.
    """
    if camera_points.shape[:-1] != keypoints.shape[:-1] or camera_points.shape[-1] != 3 or keypoints.shape[-1] != 3:
        raise ValueError(f"expected (..., N, 3) points and keypoints, got {camera_points.shape} and {keypoints.shape}")
    weight = np.clip(np.nan_to_num(keypoints[..., 2]), 0.0, 1.0)[..., None]
    total = weight.sum(axis=-2, keepdims=True)
    xy, target = camera_points[..., :2], np.nan_to_num(keypoints[..., :2])
    xy_mean = (weight * xy).sum(axis=-2, keepdims=True) / np.maximum(total, _EPS)
    target_mean = (weight * target).sum(axis=-2, keepdims=True) / np.maximum(total, _EPS)
    centred = xy - xy_mean
    scale = (weight * centred * (target - target_mean)).sum(axis=(-2, -1), keepdims=True) / np.maximum(
        (weight * centred**2).sum(axis=(-2, -1), keepdims=True), _EPS)
    projected = scale * centred + target_mean
    return np.where(total > _EPS, projected, np.nan)


def _sample_frames(num_frames: int, count: int) -> np.ndarray:
    if count < 1:
        raise ValueError(f"frames must be at least 1, got {count}")
    return np.unique(np.linspace(0, num_frames - 1, min(count, num_frames)).round().astype(int))


def _view_window(joints: np.ndarray, width: int, height: int) -> tuple[float, float, float, float]:
    """``(x0, x1, y0, y1)`` pixels around a view's confident ``(T, N, 3)`` joints of the whole clip
    (with a margin), or the whole image when none is confident."""
    confident = joints[..., 2] > 0
    if not confident.any():
        return 0.0, float(width), 0.0, float(height)
    xy = joints[confident][:, :2]
    low, high = xy.min(axis=0), xy.max(axis=0)
    margin = _WINDOW_MARGIN * float((high - low).max()) + 1.0
    return low[0] - margin, high[0] + margin, low[1] - margin, high[1] + margin


def _draw_bones_2d(axes: plt.Axes, points: np.ndarray, valid: np.ndarray, colour: str, width: float) -> None:
    for a, b in INPUT_BONES:
        if valid[a] and valid[b]:
            axes.plot(points[[a, b], 0], points[[a, b], 1], color=colour, linewidth=width, solid_capstyle="round")


def _floor_grid(axes: Axes3D, centre: np.ndarray, half: float) -> None:
    """Grid lines on the floor ``y = 0`` (drawn in matplotlib's x/y plane, world y as matplotlib z)."""
    ticks = np.linspace(-half, half, 9)
    for tick in ticks:
        axes.plot([centre[0] + tick] * 2, [centre[2] - half, centre[2] + half], [0.0, 0.0], color="0.8", linewidth=0.6)
        axes.plot([centre[0] - half, centre[0] + half], [centre[2] + tick] * 2, [0.0, 0.0], color="0.8", linewidth=0.6)


def _setup_3d(axes: Axes3D, points: np.ndarray) -> None:
    """Equal-scale limits around ``(..., 3)`` world points, floor grid, Y up."""
    flat = points.reshape(-1, 3)
    centre = (flat.min(axis=0) + flat.max(axis=0)) / 2.0
    half = max(float(np.ptp(flat[:, [0, 2]], axis=0).max()) / 2.0, 1.0) * 1.05
    bottom, top = min(0.0, float(flat[:, 1].min())), max(2.0, 1.1 * float(flat[:, 1].max()))
    _floor_grid(axes, centre, half)
    axes.set_xlim(centre[0] - half, centre[0] + half)
    axes.set_ylim(centre[2] - half, centre[2] + half)
    axes.set_zlim(bottom, top)
    axes.set_box_aspect((2 * half, 2 * half, top - bottom))
    axes.set_xlabel("x")
    axes.set_ylabel("z")
    axes.set_zlabel("y (up)")
    for axis in (axes.xaxis, axes.yaxis, axes.zaxis):
        axis.set_major_locator(MaxNLocator(3))
    axes.tick_params(labelsize=6)
    axes.view_init(elev=15.0, azim=-60.0)


def _skeleton_lines(axes: Axes3D, motion: Motion, points: np.ndarray, alpha: float = 1.0) -> list:
    """Draw the bones of one frame's ``(J + E, 3)`` world points; return the line artists."""
    parents = motion.skeleton.point_parents
    names = motion.skeleton.point_names
    lines = []
    for child in range(1, len(parents)):
        colour = LEFT_COLOUR if names[child].startswith("Left") else RIGHT_COLOUR if names[child].startswith("Right") else SKELETON_COLOUR
        pair = points[[parents[child], child]]
        lines.extend(axes.plot(pair[:, 0], pair[:, 2], pair[:, 1], color=colour, linewidth=2.0, alpha=alpha))
    return lines


def _view_keypoints(motion: Motion, clip: "KeypointClip") -> tuple[np.ndarray, list[int | None]]:
    """``(K, T, 19, 3)`` input joints of ``clip`` and, per view, the motion's camera index (or ``None``)."""
    from flex2anim.keypoints.mapping import to_input_joints

    joints = to_input_joints(clip)
    if joints.shape[1] != motion.num_frames:
        raise InputError(f"the keypoints have {joints.shape[1]} frames, the motion {motion.num_frames}", clip.source or None)
    camera_names = motion.cameras.names if motion.cameras is not None else ()
    names = [view.name for view in clip.views]
    if all(name in camera_names for name in names):
        return joints, [camera_names.index(name) for name in names]
    if len(camera_names) == len(names):
        return joints, list(range(len(names)))
    return joints, [None] * len(names)


def _box(figure: Figure, axes: plt.Axes) -> tuple[int, int, int, int]:
    width, height = figure.canvas.get_width_height()
    x0, y0, x1, y1 = axes.get_position().extents
    return int(x0 * width), int((1 - y1) * height), int(x1 * width), int((1 - y0) * height)


def render_contact_sheet(motion: Motion, keypoints: "KeypointClip | None", path: str | Path, frames: int = 6,
                         background: Callable[[int, int], np.ndarray] | None = None) -> ContactSheet:
    """Render the contact sheet of ``motion`` (see the module docstring) to the PNG ``path``.

    Args:
        motion: the reconstruction.
        keypoints: the clip it was reconstructed from (any layout), or ``None`` for the 3D view
            and the contact timeline only.  Its views are matched to the motion's camera tracks
            by name, else by order.
        path: output ``.png``, written atomically.
        frames: how many evenly spaced frames to show.
        background: ``(view index, frame) -> (height, width, 3)`` RGB image drawn under that
            view's panel (the video frame), or ``None``.
    """
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise InputError("a contact sheet is a .png", path)
    shown = _sample_frames(motion.num_frames, frames)
    world = motion.world_points()
    rows = 0 if keypoints is None else keypoints.num_views
    columns = max(len(shown), 4)
    figure = plt.figure(figsize=(_PANEL_INCHES * columns, _PANEL_INCHES * (rows + 1.4)), dpi=_DPI)
    grid = figure.add_gridspec(rows + 1, columns, height_ratios=[1.0] * rows + [1.4], hspace=0.25, wspace=0.08,
                               left=0.02, right=0.98, top=1.0 - 0.3 / (rows + 1.4), bottom=0.45 / (rows + 1.4))
    panels: dict[str, plt.Axes] = {}
    confidence = None
    if keypoints is not None:
        joints, camera_of_view = _view_keypoints(motion, keypoints)
        confidence = joints[..., 2].mean(axis=-1)
        in_camera = camera_frame_points(motion)[:, :, list(INPUT_INDICES)] if motion.cameras is not None else None
        for row, view in enumerate(keypoints.views):
            camera = camera_of_view[row]
            window = _view_window(joints[row], view.width, view.height)
            for column, frame in enumerate(shown):
                axes = figure.add_subplot(grid[row, column])
                points = joints[row, frame]
                valid = points[:, 2] > 0
                if background is not None:
                    axes.imshow(background(row, int(frame)), extent=(0, view.width, view.height, 0), interpolation="bilinear")
                _draw_bones_2d(axes, points, valid, KEYPOINT_COLOUR, 1.5)
                axes.scatter(points[valid, 0], points[valid, 1], s=6, color=KEYPOINT_COLOUR, zorder=3)
                if camera is not None and in_camera is not None:
                    projected = weak_perspective_projection(in_camera[camera, frame], points)
                    _draw_bones_2d(axes, projected, np.isfinite(projected[:, 0]), SKELETON_COLOUR, 2.0)
                axes.add_patch(Rectangle((0, 0), view.width, view.height, fill=False, edgecolor="0.6", linewidth=0.8))
                axes.set_xlim(window[0], window[1])
                axes.set_ylim(window[3], window[2])
                axes.set_aspect("equal")
                axes.set_xticks([])
                axes.set_yticks([])
                axes.set_title(f"{view.name} ({view.width}×{view.height}) · frame {frame}", fontsize=7)
                panels[f"{view.name}/{frame}"] = axes

    half = columns // 2
    axes3d = figure.add_subplot(grid[rows, :half], projection="3d")
    _setup_3d(axes3d, world[shown])
    for order, frame in enumerate(shown):
        _skeleton_lines(axes3d, motion, world[frame], alpha=0.3 + 0.7 * (order + 1) / len(shown))
    axes3d.set_title("world (Y up, floor y = 0)", fontsize=8)
    panels["3d"] = axes3d

    timeline = figure.add_subplot(grid[rows, half:])
    seconds = np.arange(motion.num_frames) / motion.fps
    if motion.contacts is not None:
        timeline.plot(seconds, motion.contacts[:, 0], color=LEFT_COLOUR, label="left foot contact")
        timeline.plot(seconds, motion.contacts[:, 1], color=RIGHT_COLOUR, label="right foot contact")
    if confidence is not None:
        for row, view in enumerate(keypoints.views):
            timeline.plot(seconds, confidence[row], linestyle=":", linewidth=1.2, label=f"{view.name} confidence")
    for frame in shown:
        timeline.axvline(seconds[frame], color="0.6", linestyle="--", linewidth=0.6)
    timeline.set_ylim(-0.05, 1.05)
    timeline.set_xlabel("time (s)", fontsize=8)
    timeline.tick_params(labelsize=7)
    if timeline.get_legend_handles_labels()[0]:
        timeline.legend(fontsize=6, loc="upper right")
    timeline.set_title("foot contacts and keypoint confidence", fontsize=8)
    panels["timeline"] = timeline

    figure.canvas.draw()
    boxes = {name: _box(figure, axes) for name, axes in panels.items()}
    size = figure.canvas.get_width_height()
    with atomic_write(path, "wb") as handle:
        figure.savefig(handle, format="png", dpi=_DPI)
    plt.close(figure)
    return ContactSheet(path, size, boxes)


def render_animation(motion: Motion, path: str | Path, step: int | None = None) -> None:
    """Render the animated 3D view of ``motion`` to ``path`` (``.gif`` or ``.mp4``), atomically.

    Args:
        motion: the reconstruction.
        path: ``.gif`` (Pillow) or ``.mp4`` (ffmpeg).
        step: draw every ``step``-th frame (the playback stays real time); default: the
            smallest step that draws at most ``MAX_ANIMATION_FRAMES`` frames.

    Raises:
        InputError: for another suffix, or ``.mp4`` without ``ffmpeg`` on the PATH.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise InputError("an animation preview is a .gif or an .mp4", path)
    if suffix == ".mp4" and shutil.which("ffmpeg") is None:
        raise InputError("writing .mp4 needs ffmpeg on the PATH; install ffmpeg or write a .gif instead", path)
    if step is None:
        step = -(-motion.num_frames // MAX_ANIMATION_FRAMES)
    if step < 1:
        raise ValueError(f"step must be at least 1, got {step}")
    world = motion.world_points()
    shown = range(0, motion.num_frames, step)
    fps = motion.fps / step
    figure = plt.figure(figsize=(5.0, 5.0), dpi=_ANIMATION_DPI)
    axes = figure.add_subplot(projection="3d")
    _setup_3d(axes, world)
    title = axes.set_title("", fontsize=8)
    lines: list = []

    def draw(frame: int) -> None:
        for line in lines:
            line.remove()
        lines[:] = _skeleton_lines(axes, motion, world[frame])
        title.set_text(f"frame {frame}  ({frame / motion.fps:.2f} s)")

    if suffix == ".gif":
        from PIL import Image

        images = []
        for frame in shown:
            draw(frame)
            figure.canvas.draw()
            images.append(Image.fromarray(np.asarray(figure.canvas.buffer_rgba())[..., :3]))
        plt.close(figure)
        with atomic_write(path, "wb") as handle:
            images[0].save(handle, format="GIF", save_all=True, append_images=images[1:],
                           duration=max(int(round(1000.0 / fps)), 20), loop=0)
        return
    from matplotlib.animation import FFMpegWriter

    writer = FFMpegWriter(fps=fps)
    with tempfile.TemporaryDirectory() as scratch:
        movie = Path(scratch) / "preview.mp4"
        with writer.saving(figure, str(movie), _ANIMATION_DPI):
            for frame in shown:
                draw(frame)
                writer.grab_frame()
        plt.close(figure)
        with atomic_write(path, "wb") as handle:
            handle.write(movie.read_bytes())
