"""Virtual camera rigs: random pinhole cameras, static or moving, that look at the subject.

World frame: Y up, floor at ``y = 0``, metres.  Camera frame (OpenCV): x right, y down,
z forward.  A camera pose is its world-from-camera rotation (columns = camera axes in world
coordinates) and its centre.  Focal lengths are drawn in image units, ``f' = f_px / max(width,
height)`` (0.45 is a wide phone lens, about 16 mm 35 mm-equivalent; 1.3 a short tele, about 47 mm).
Heights run from floor level to overhead (a mixture: mostly eye level, some low, some high).

A camera is *static* (pose and focal fixed for the whole window) or *moving*, of one kind
(equally likely): ``orbit`` (circles the subject while tracking it), ``track`` (pan/tilt from a
fixed place, following the subject with a lag), ``dolly`` (moves along a straight line while
tracking), ``zoom`` (fixed pose, smooth focal change) or ``handheld`` (fixed aim with small
smooth rotation and position shake).  Orbit, track and dolly cameras may also zoom and shake.
Every camera has a small constant roll and aims slightly off the subject; large rolls (up to
+-45 degrees) are added afterwards as an exact in-plane rotation (:func:`roll_views`, used by
``flex2anim.data.sample``).  :func:`rig_azimuths` spreads a static rig's cameras around the
subject.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter
from scipy.spatial.transform import Rotation

from flex2anim.camera import look_at

#: (width, height, weight) of the image sizes drawn; about 70 % landscape, 30 % portrait.
RESOLUTIONS: tuple[tuple[int, int, float], ...] = (
    (1920, 1080, 0.30), (1280, 720, 0.14), (3840, 2160, 0.10), (2704, 1520, 0.05),
    (1440, 1080, 0.04), (640, 480, 0.04), (1080, 1920, 0.14), (1088, 1920, 0.05),
    (720, 1280, 0.08), (2160, 3840, 0.06),
)
MOVING_KINDS: tuple[str, ...] = ("orbit", "track", "dolly", "zoom", "handheld")
_TRACKING_KINDS = ("orbit", "track", "dolly")


@dataclass(frozen=True)
class CameraConfig:
    """Distribution of the virtual cameras (angles in degrees, lengths in metres, time in s).

    Attributes:
        distance_range: horizontal distance from the subject's mean root position.
        height_range: camera height above the floor, floor level to overhead.
        typical_height_range, typical_height_prob: the eye-level heights drawn with this
            probability (else uniform over ``height_range``).
        focal_range: focal length in image units, ``f_px / max(width, height)`` (log-uniform).
        body_fraction_range: wanted body height as a fraction of the image height (the
            focal or distance is adjusted towards it, within the ranges above).
        roll_sigma, max_roll: constant camera roll (normal, clipped) of the camera itself.
        wide_roll_prob, wide_roll: probability and range (uniform, +-) of an extra in-plane
            roll of a view (:func:`draw_view_roll`), else a normal one of ``roll_sigma``.
        aim_jitter: constant aim offset as a fraction of the half field of view.
        principal_jitter: principal-point offset std as a fraction of the long side.
        orbit_speed: orbit angular speed range (either direction).
        dolly_speed: dolly speed range.
        track_lag: time constant range of the tracking (pan/tilt) smoothing.
        zoom_prob, zoom_range: probability that an orbit/track/dolly camera also zooms, and the
            range of the total focal factor of a zoom.
        shake_prob, shake_sigma: probability that an orbit/track/dolly camera also shakes, and
            the range of the shake's rotation std.
        resolutions: ``(width, height, weight)`` image sizes.
    """

    distance_range: tuple[float, float] = (2.0, 9.0)
    height_range: tuple[float, float] = (0.05, 5.0)
    typical_height_range: tuple[float, float] = (0.8, 2.0)
    typical_height_prob: float = 0.6
    focal_range: tuple[float, float] = (0.45, 1.3)
    body_fraction_range: tuple[float, float] = (0.3, 0.9)
    roll_sigma: float = 2.0
    max_roll: float = 6.0
    wide_roll_prob: float = 0.5
    wide_roll: float = 45.0
    aim_jitter: float = 0.15
    principal_jitter: float = 0.01
    orbit_speed: tuple[float, float] = (5.0, 40.0)
    dolly_speed: tuple[float, float] = (0.2, 1.2)
    track_lag: tuple[float, float] = (0.05, 0.6)
    zoom_prob: float = 0.25
    zoom_range: tuple[float, float] = (0.6, 1.6)
    shake_prob: float = 0.3
    shake_sigma: tuple[float, float] = (0.1, 0.8)
    resolutions: tuple[tuple[int, int, float], ...] = RESOLUTIONS


@dataclass(frozen=True)
class CameraTrack:
    """One camera over ``T`` frames.

    Attributes:
        rotations: ``(T, 3, 3)`` world-from-camera rotations.
        centres: ``(T, 3)`` camera centres in the world, metres.
        focal_px: ``(T,)`` focal lengths in pixels.
        principal_px: ``(2,)`` principal point in pixels.
        image_size: ``(2,)`` width and height in pixels.
        kind: ``"static"`` or one of :data:`MOVING_KINDS`, orbit/track/dolly with ``"+zoom"``
            and/or ``"+shake"`` when they also zoom or shake.
    """

    rotations: np.ndarray
    centres: np.ndarray
    focal_px: np.ndarray
    principal_px: np.ndarray
    image_size: np.ndarray
    kind: str


def roll_matrices(angles: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` rotations by ``angles`` (radians) about the camera z axis (optical axis).

    A view rolled by ``a`` sees camera-frame points ``R @ p``; with square pixels its image is
    the original one rotated by ``a`` about the principal point (clockwise on screen, y down).
    """
    cos, sin = np.cos(angles), np.sin(angles)
    zero, one = np.zeros_like(cos), np.ones_like(cos)
    return np.stack([np.stack([cos, -sin, zero], -1), np.stack([sin, cos, zero], -1),
                     np.stack([zero, zero, one], -1)], -2)


def roll_views(
    angles: np.ndarray, pixels: np.ndarray, principal_px: np.ndarray, camera_points: np.ndarray,
    camera_rotations: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll each view about its optical axis: the exact in-plane rotation augmentation.

    The 2D rotates about the principal point and the camera-frame 3D about the camera z axis,
    so projecting the rolled 3D (square pixels) gives the rolled 2D exactly.

    Args:
        angles: ``(K,)`` roll angles, radians.
        pixels: ``(K, T, P, 2)`` pixel positions.
        principal_px: ``(K, 2)`` principal points, pixels.
        camera_points: ``(K, T, Q, 3)`` camera-frame points (any root-relative or absolute).
        camera_rotations: ``(K, T, 3, 3)`` world-from-camera rotations.

    Returns:
        ``(pixels, camera_points, camera_rotations)`` of the rolled views.
    """
    roll = roll_matrices(np.asarray(angles, dtype=np.float64))[:, None]
    centre = principal_px[:, None, None, :]
    rolled_pixels = np.einsum("ktij,ktpj->ktpi", roll[..., :2, :2], pixels - centre) + centre
    rolled_points = np.einsum("ktij,ktpj->ktpi", roll, camera_points)
    return rolled_pixels, rolled_points, camera_rotations @ np.swapaxes(roll, -1, -2)


def draw_view_roll(rng: np.random.Generator, config: "CameraConfig") -> float:
    """An extra in-plane roll of one view, radians: uniform over ``+-wide_roll`` with
    probability ``wide_roll_prob``, else normal with ``roll_sigma`` (degrees in the config)."""
    if rng.random() < config.wide_roll_prob:
        return float(np.radians(rng.uniform(-config.wide_roll, config.wide_roll)))
    return float(np.radians(rng.normal(0.0, config.roll_sigma)))


def rig_azimuths(rng: np.random.Generator, views: int, jitter: float = 0.35) -> np.ndarray:
    """``(views,)`` azimuths in radians of a rig around the subject: evenly spread from a random
    start, each moved by up to ``+-jitter`` of the spacing."""
    spacing = 2.0 * np.pi / views
    return rng.uniform(0.0, 2.0 * np.pi) + spacing * (np.arange(views) + rng.uniform(-jitter, jitter, views))


def _draw_height(rng: np.random.Generator, config: "CameraConfig") -> float:
    """A camera height in metres (see :class:`CameraConfig`)."""
    if rng.random() < config.typical_height_prob:
        return float(rng.uniform(*config.typical_height_range))
    return float(rng.uniform(*config.height_range))


def _smooth_noise(rng: np.random.Generator, frames: int, dims: int, coefficient: float) -> np.ndarray:
    """``(frames, dims)`` unit-variance AR(1) noise with the given one-frame correlation."""
    white = rng.standard_normal((frames, dims))
    white[0] /= np.sqrt(1.0 - coefficient**2)
    return lfilter([np.sqrt(1.0 - coefficient**2)], [1.0, -coefficient], white, axis=0)


def _track(targets: np.ndarray, lag_frames: float) -> np.ndarray:
    """``(T, 3)`` exponentially smoothed ``targets`` (a camera operator following the subject)."""
    keep = np.exp(-1.0 / max(lag_frames, 1e-3))
    smoothed, _ = lfilter([1.0 - keep], [1.0, -keep], targets, axis=0, zi=keep * targets[:1])
    return smoothed


def sample_camera(
    rng: np.random.Generator,
    root_positions: np.ndarray,
    body_height: float,
    fps: float,
    config: CameraConfig = CameraConfig(),
    moving: bool = False,
    azimuth: float | None = None,
) -> CameraTrack:
    """One random camera filming a subject.

    Args:
        rng: the random generator.
        root_positions: ``(T, 3)`` the subject's world root positions, metres.
        body_height: the subject's height in metres (framing).
        fps: frame rate of the window (speeds are per second).
        config: the camera distribution.
        moving: a moving camera (one of :data:`MOVING_KINDS`, equally likely) or a static one.
        azimuth: the camera's (starting) direction from the subject, radians about world Y
            (random when omitted; :func:`rig_azimuths` for a rig).

    Returns:
        the :class:`CameraTrack`.
    """
    frames = root_positions.shape[0]
    times = np.arange(frames) / fps
    weights = np.array([r[2] for r in config.resolutions])
    width, height, _ = config.resolutions[rng.choice(len(weights), p=weights / weights.sum())]
    image_size = np.array([width, height], dtype=np.float64)
    kind = str(rng.choice(MOVING_KINDS)) if moving else "static"

    centre = root_positions.mean(axis=0)
    extent = np.ptp(root_positions[:, [0, 2]], axis=0).max() + 0.8 * body_height
    long_side = float(image_size.max())
    focal = long_side * np.exp(rng.uniform(*np.log(config.focal_range)))
    fraction = rng.uniform(*config.body_fraction_range)
    distance = focal * body_height / (fraction * height)
    if kind not in ("orbit", "track"):  # cameras that do not keep their distance to a moving subject
        distance = max(distance, focal * extent / (0.9 * width))
    distance = float(np.clip(distance, *config.distance_range))
    fmin, fmax = long_side * np.array(config.focal_range)
    low, high = np.array(config.body_fraction_range) * height * distance / body_height
    focal = float(np.clip(np.clip(focal, low, high), fmin, fmax))

    azimuth = np.full(frames, rng.uniform(0.0, 2.0 * np.pi) if azimuth is None else azimuth)
    if kind == "orbit":
        azimuth += np.radians(rng.uniform(*config.orbit_speed)) * rng.choice([-1.0, 1.0]) * times
    centres = np.stack([centre[0] + distance * np.sin(azimuth), np.full(frames, _draw_height(rng, config)),
                        centre[2] + distance * np.cos(azimuth)], axis=-1)
    if kind == "dolly":
        angle = rng.uniform(0.0, 2.0 * np.pi)
        velocity = rng.uniform(*config.dolly_speed) * np.array([np.sin(angle), 0.0, np.cos(angle)])
        paths = [centres + sign * times[:, None] * velocity for sign in (1.0, -1.0)]
        nearest = [np.linalg.norm((path - root_positions)[:, [0, 2]], axis=-1).min() for path in paths]
        # Move away from the subject rather than into it (the subject moves too).
        centres = paths[0] if nearest[0] >= min(config.distance_range[0], nearest[1]) else paths[1]

    if kind not in _TRACKING_KINDS:
        targets = np.broadcast_to(centre, (frames, 3))
    else:
        targets = _track(root_positions, rng.uniform(*config.track_lag) * fps)
    half_fov = np.arctan(0.5 * image_size / focal)
    yaw, pitch = rng.uniform(-1.0, 1.0, 2) * config.aim_jitter * half_fov
    roll = np.radians(np.clip(rng.normal(0.0, config.roll_sigma), -config.max_roll, config.max_roll))
    offsets = np.broadcast_to(np.array([pitch, yaw, roll]), (frames, 3)).copy()

    focal_px = np.full(frames, focal)
    tracking = kind in _TRACKING_KINDS
    if kind == "zoom" or (tracking and rng.random() < config.zoom_prob):
        kind = kind if kind == "zoom" else kind + "+zoom"
        progress = times / max(times[-1], 1e-9)
        ease = progress * progress * (3.0 - 2.0 * progress)
        focal_px = np.clip(focal * np.exp(np.log(rng.uniform(*config.zoom_range)) * ease), fmin, fmax)
    if kind == "handheld" or (tracking and rng.random() < config.shake_prob):
        kind = kind if kind == "handheld" else kind + "+shake"
        sigma = np.radians(rng.uniform(*config.shake_sigma))
        offsets += sigma * _smooth_noise(rng, frames, 3, 0.8)
        centres = centres + 0.01 * _smooth_noise(rng, frames, 3, 0.8)

    rotations = look_at(centres, targets) @ Rotation.from_euler("xyz", offsets).as_matrix()
    principal = image_size / 2.0 + rng.normal(0.0, config.principal_jitter, 2) * image_size.max()
    return CameraTrack(rotations, centres, focal_px, principal, image_size, kind)
