"""Animated previews on the real video frames: each view's detections (blue) and the
reconstruction reprojected onto them (red), side by side, as a GIF (Pillow) or MP4 (OpenCV).

The reprojection is the contact sheet's (:func:`flex2anim.preview.weak_perspective_projection`
of the camera-frame skeleton onto the view's input joints).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from flex2anim.atomic import atomic_write
from flex2anim.errors import InputError
from flex2anim.keypoints.clip import KeypointClip
from flex2anim.motion import Motion

#: Height of each view's tile, pixels.
TILE_HEIGHT = 360
#: Most frames drawn (every n-th frame beyond that; playback stays real time).
MAX_FRAMES = 300
_BLUE, _RED = (31, 119, 180), (214, 39, 40)


def render_video_preview(motion: Motion, clip: KeypointClip, frames: Callable[[int, int], np.ndarray], path: str | Path) -> None:
    """Write ``path`` (``.gif`` or ``.mp4``) atomically: one image per drawn clip frame, the views
    side by side, each its video frame (``frames(view, clip frame)``) with the overlays."""
    import cv2

    from flex2anim.motion import camera_frame_points
    from flex2anim.keypoints.mapping import to_input_joints
    from flex2anim.preview import INPUT_BONES, weak_perspective_projection
    from flex2anim.skeleton import INPUT_INDICES

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise InputError("an animation preview is a .gif or an .mp4", path)
    joints = to_input_joints(clip)
    in_camera = camera_frame_points(motion)[:, :, list(INPUT_INDICES)] if motion.cameras is not None else None
    step = -(-clip.num_frames // MAX_FRAMES)
    images = []
    for t in range(0, clip.num_frames, step):
        tiles = []
        for k, view in enumerate(clip.views):
            scale = TILE_HEIGHT / view.height
            tile = cv2.resize(frames(k, t), (int(round(view.width * scale)), TILE_HEIGHT), interpolation=cv2.INTER_AREA)
            points = joints[k, t]
            layers = [(points[:, :2], points[:, 2] > 0, _BLUE, 2)]
            if in_camera is not None and k < len(in_camera):
                projected = weak_perspective_projection(in_camera[k, t], points)
                layers.append((projected, np.isfinite(projected[:, 0]), _RED, 2))
            for xy, valid, colour, width in layers:
                for a, b in INPUT_BONES:
                    if valid[a] and valid[b]:
                        cv2.line(tile, tuple(int(v) for v in xy[a] * scale), tuple(int(v) for v in xy[b] * scale),
                                 colour, width, cv2.LINE_AA)
            cv2.putText(tile, f"{view.name} {t}", (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2, cv2.LINE_AA)
            tiles.append(tile)
        images.append(np.concatenate(tiles, axis=1))
    fps = clip.fps / step
    if suffix == ".gif":
        from PIL import Image

        pictures = [Image.fromarray(image) for image in images]
        with atomic_write(path, "wb") as handle:
            pictures[0].save(handle, format="GIF", save_all=True, append_images=pictures[1:],
                             duration=max(int(round(1000.0 / fps)), 20), loop=0)
        return
    import tempfile

    with tempfile.TemporaryDirectory() as scratch:
        movie = Path(scratch) / "preview.mp4"
        height, width = images[0].shape[:2]
        writer = cv2.VideoWriter(str(movie), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
        for image in images:
            writer.write(cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        writer.release()
        with atomic_write(path, "wb") as handle:
            handle.write(movie.read_bytes())
