"""One training sample: a window of a mocap clip, a random body, K random cameras, 2D detections.

Steps (all randomness from one ``numpy.random.Generator``, so a sample is a pure function of
its seed):

1. window: ``T`` frames at ``fps * (1 + U(-fps_jitter, fps_jitter))`` from a random start,
   rotations slerped, root and contacts interpolated (contacts: nearest frame);
2. body: random symmetric bone lengths (:func:`augment.random_bone_lengths`); the root track is
   scaled by the ratio of leg heights so the feet stay on the floor and strides fit the legs;
3. mirroring with probability ``mirror_prob``; a random yaw about the world Y axis and the
   window's mean root moved above the origin;
4. world points = FK(canonical skeleton with these lengths, the rotations, the root);
5. K cameras (:mod:`cameras`): with probability ``rig_prob`` (K >= 2) a static rig spread
   around the subject, else each camera alone (moving with probability ``moving``);
6. projection (:mod:`projection`), an in-plane roll of every view (:func:`cameras.roll_views`,
   2D and camera-frame 3D together), detector noise (:mod:`noise`) and the model's input
   normalisation (``flex2anim.normalize.model_inputs``).

The keys of the returned dict are documented in :func:`make_sample`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from flex2anim.camera import in_front, world_to_camera
from flex2anim.data.augment import (
    BoneLengthConfig,
    leg_height,
    mirror_motion,
    random_bone_lengths,
    rest_height,
    resample_indices,
    yaw_quat,
)
from flex2anim.data.cameras import CameraConfig, draw_view_roll, rig_azimuths, roll_views, sample_camera
from flex2anim.data.clips import Clip
from flex2anim.data.noise import NoiseConfig, detector_keypoints, self_occluded
from flex2anim.data.projection import camera_to_pixels
from flex2anim.kinematics import skeleton_points
from flex2anim.normalize import model_inputs
from flex2anim.resample import interpolate_linear, interpolate_quats
from flex2anim.rotations import quat_multiply, quat_to_matrix
from flex2anim.skeleton import INPUT_INDICES, Skeleton

#: Probabilities of K = 1 .. 8 views (mostly 2 to 4).
VIEW_PROBABILITIES: tuple[float, ...] = (0.08, 0.24, 0.24, 0.20, 0.08, 0.06, 0.05, 0.05)


@dataclass(frozen=True)
class SampleConfig:
    """How samples are drawn.

    Attributes:
        window: frames ``T`` per sample.
        fps: target frame rate (24 to 60 are sensible).
        fps_jitter: relative random change of the frame rate (0 = exactly ``fps``).
        views: a fixed view count K, or probabilities of K = 1, 2, ... (:data:`VIEW_PROBABILITIES`).
        noise: detector noise level (0 = exact projections with confidence 1).
        moving: probability that a camera moves (each view drawn alone); 0 = all static.
        rig_prob: probability that the K >= 2 views are a static rig around the subject.
        roll: apply the views' in-plane roll (``cameras.draw_view_roll``); False = none.
        mirror_prob: probability of a left/right mirrored motion.
        bones: the bone-length distribution.
        cameras: the camera distribution.
        detector: the detector noise model.
    """

    window: int = 64
    fps: float = 30.0
    fps_jitter: float = 0.0
    views: int | tuple[float, ...] = VIEW_PROBABILITIES
    noise: float = 1.0
    moving: float = 0.5
    rig_prob: float = 0.25
    roll: bool = True
    mirror_prob: float = 0.5
    bones: BoneLengthConfig = field(default_factory=BoneLengthConfig)
    cameras: CameraConfig = field(default_factory=CameraConfig)
    detector: NoiseConfig = field(default_factory=NoiseConfig)

    def __post_init__(self) -> None:
        if self.window < 2:
            raise ValueError(f"window must be at least 2 frames, got {self.window}")
        if not 0 < self.fps or not 0 <= self.fps_jitter < 1:
            raise ValueError(f"bad fps {self.fps} or fps_jitter {self.fps_jitter}")
        if isinstance(self.views, int):
            if not 1 <= self.views:
                raise ValueError(f"views must be >= 1, got {self.views}")
        elif not self.views or min(self.views) < 0 or sum(self.views) <= 0:
            raise ValueError(f"view probabilities must be non-negative with a positive sum, got {self.views}")

    @property
    def max_views(self) -> int:
        return self.views if isinstance(self.views, int) else len(self.views)


def draw_view_count(rng: np.random.Generator, views: int | tuple[float, ...]) -> int:
    """K: ``views`` itself when an int, else drawn with probabilities for K = 1, 2, ..."""
    if isinstance(views, int):
        return views
    probabilities = np.asarray(views, dtype=np.float64)
    return int(rng.choice(len(probabilities), p=probabilities / probabilities.sum())) + 1


@dataclass(frozen=True)
class WindowMotion:
    """A sample's motion in the world (steps 1-4 of the module docstring).

    Attributes:
        rotations: ``(T, J, 4)`` local XYZW quaternions, joint 0 = root in the world.
        root_positions: ``(T, 3)`` world root positions, metres, Y up, floor at ``y = 0``.
        contacts: ``(T, 2)`` float32 left/right foot contacts.
        bone_lengths: ``(NUM_BONES,)`` the random body's bone lengths, metres.
        fps: frame rate of the window.
    """

    rotations: np.ndarray
    root_positions: np.ndarray
    contacts: np.ndarray
    bone_lengths: np.ndarray
    fps: float


def draw_motion(clip: Clip, rng: np.random.Generator, config: SampleConfig = SampleConfig()) -> WindowMotion:
    """A random window of ``clip`` on a random body, maybe mirrored, turned and centred."""
    frames = config.window
    fps = config.fps * (1.0 + rng.uniform(-config.fps_jitter, config.fps_jitter))
    span = (frames - 1) * clip.fps / fps
    start = rng.uniform(0.0, max(clip.num_frames - 1 - span, 0.0))
    index = resample_indices(clip.num_frames, clip.fps, fps, frames, start)
    rotations = interpolate_quats(clip.rotations.astype(np.float64), index)
    root = interpolate_linear(clip.root_positions.astype(np.float64), index)
    contacts = clip.contacts[np.rint(index).astype(np.int64)].astype(np.float32)

    lengths = random_bone_lengths(rng, config.bones)
    root = root * (leg_height(lengths) / leg_height(clip.bone_lengths))
    if rng.random() < config.mirror_prob:
        rotations, root = mirror_motion(rotations, root)
        contacts = contacts[:, ::-1].copy()
    yaw = rng.uniform(0.0, 2.0 * np.pi)
    rotations[:, 0] = quat_multiply(yaw_quat(yaw)[None], rotations[:, 0])
    root = root @ quat_to_matrix(yaw_quat(yaw)).T
    root[:, [0, 2]] -= root[:, [0, 2]].mean(axis=0)
    return WindowMotion(rotations, root, contacts, lengths, fps)


def make_sample(clip: Clip, rng: np.random.Generator, config: SampleConfig = SampleConfig()) -> dict[str, np.ndarray]:
    """One sample from ``clip`` (float32 arrays unless said; ``K`` views, ``T`` frames).

    Returns a dict with:
        ``inputs`` (K, T, 60): normalised model input (``normalize.model_inputs``);
        ``keypoints_px`` (K, T, 19, 3): pixel x, y (top-left origin, y down) and confidence of
        the input joints (``skeleton.INPUT_JOINT_NAMES``); missing: c = 0, x = y = 0;
        ``image_size`` (K, 2): width, height in pixels;
        ``view_mask`` (K,) bool: True for real views (all True here; padding in ``collate``);
        ``bone_lengths`` (15,): metres, ``skeleton.BONE_NAMES`` order;
        ``local_rotations`` (T, 21, 3, 3): local joint rotations, joint 0 = root in the WORLD;
        ``root_rotations`` (K, T, 3, 3): root rotation in each camera frame;
        ``root_camera`` (K, T, 3): root position in each camera frame, metres;
        ``root_depth`` (K, T): root depth z / f' (metres; f' = focal_px / max(width, height));
        ``points_camera`` (K, T, 26, 3): all joints and end sites (``POINT_NAMES``) in each
        camera frame, minus the root, metres;
        ``contacts`` (T, 2): left/right foot contact in {0, 1};
        ``camera_rotations`` (K, T, 3, 3): world-from-camera rotations;
        ``camera_centres`` (K, T, 3): camera centres in the world, metres;
        ``focal_px`` (K, T), ``principal_px`` (K, 2): intrinsics in pixels (never model input);
        ``root_world`` (T, 3): root position in the world, metres (floor y = 0);
        ``fps`` (): the window's frame rate.
    Camera frames: x right, y down, z forward; world: Y up.
    """
    motion = draw_motion(clip, rng, config)
    skeleton = Skeleton.from_bone_lengths(motion.bone_lengths)
    local = quat_to_matrix(motion.rotations)
    world = skeleton_points(skeleton, local, motion.root_positions)

    views = draw_view_count(rng, config.views)
    body_height = rest_height(motion.bone_lengths)
    rig = views >= 2 and rng.random() < config.rig_prob
    azimuths = rig_azimuths(rng, views) if rig else [None] * views
    tracks = [
        sample_camera(rng, motion.root_positions, body_height, motion.fps, config.cameras,
                      moving=not rig and rng.random() < config.moving, azimuth=azimuth)
        for azimuth in azimuths
    ]
    cam_rot = np.stack([t.rotations for t in tracks])
    centres = np.stack([t.centres for t in tracks])
    focal = np.stack([t.focal_px for t in tracks])
    principal = np.stack([t.principal_px for t in tracks])
    image_size = np.stack([t.image_size for t in tracks])

    camera_points = world_to_camera(world[None], cam_rot, centres)
    pixels = camera_to_pixels(camera_points[:, :, list(INPUT_INDICES)], focal, principal)
    if config.roll:
        rolls = np.array([draw_view_roll(rng, config.cameras) for _ in range(views)])
        pixels, camera_points, cam_rot = roll_views(rolls, pixels, principal, camera_points, cam_rot)
    inputs_camera = camera_points[:, :, list(INPUT_INDICES)]
    occluded = self_occluded(inputs_camera, pixels, focal, config.detector.torso_half_width)
    keypoints = detector_keypoints(rng, pixels, in_front(inputs_camera), image_size, config.noise, config.detector,
                                   occluded)
    keypoints = keypoints.astype(np.float32)
    root_camera = camera_points[:, :, 0]
    return {
        "inputs": model_inputs(keypoints, image_size[:, 0], image_size[:, 1]),
        "keypoints_px": keypoints,
        "image_size": image_size.astype(np.float32),
        "view_mask": np.ones(views, dtype=bool),
        "bone_lengths": motion.bone_lengths.astype(np.float32),
        "local_rotations": local.astype(np.float32),
        "root_rotations": (np.swapaxes(cam_rot, -1, -2) @ local[None, :, 0]).astype(np.float32),
        "root_camera": root_camera.astype(np.float32),
        "root_depth": (root_camera[..., 2] * image_size.max(axis=1)[:, None] / focal).astype(np.float32),
        "points_camera": (camera_points - root_camera[:, :, None]).astype(np.float32),
        "contacts": motion.contacts,
        "camera_rotations": cam_rot.astype(np.float32),
        "camera_centres": centres.astype(np.float32),
        "focal_px": focal.astype(np.float32),
        "principal_px": principal.astype(np.float32),
        "root_world": motion.root_positions.astype(np.float32),
        "fps": np.float32(motion.fps),
    }
