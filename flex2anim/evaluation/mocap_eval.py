"""The benchmark on mocap: seeded synthetic views of validation clips, every method side by side.

Views are synthesised exactly as for training (``flex2anim.data.make_validation_batches``), for
every view count, with and without detector noise, with static and with moving cameras; the
methods of :func:`flex2anim.evaluation.suite.default_methods` all run on the same samples.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch

from flex2anim.errors import InputError, files_label
from flex2anim.evaluation.report import MetricRow
from flex2anim.evaluation.suite import MethodSpec, Sample, evaluate_setting

#: Detector noise level of the "noisy" settings (``flex2anim.data`` noise scale; 0 = exact 2D).
NOISE_LEVEL = 1.0


@dataclass(frozen=True)
class EvalConfig:
    """What the benchmark runs.

    Attributes:
        views: the view counts K.
        frames: frames T per sample (at ``fps``).
        seed: seed of the samples and of the baselines' random draws.
        noise: the detector-noise settings (False = exact 2D, True = :data:`NOISE_LEVEL`).
        moving: the camera settings (False = static, True = moving).
        fps: frame rate of the samples.
    """

    views: tuple[int, ...] = (1, 2, 3, 4, 8)
    frames: int = 64
    seed: int = 0
    noise: tuple[bool, ...] = (False, True)
    moving: tuple[bool, ...] = (False, True)
    fps: float = 30.0

    def __post_init__(self) -> None:
        if not self.views or min(self.views) < 1:
            raise InputError(f"view counts must be positive, got {self.views}")
        if self.frames < 3:
            raise InputError(f"frames must be at least 3 (acceleration), got {self.frames}")


def select_clip_files(folders: Sequence[str | Path], count: int, seed: int) -> list[Path]:
    """``count`` mocap files of the validation split under ``folders`` (all files when none is a
    validation clip), drawn without replacement with ``seed``, in a stable order."""
    from flex2anim.data.clips import clip_split
    from flex2anim.mocap import find_mocap_files

    if count < 1:
        raise InputError(f"--clips must be positive, got {count}")
    files = find_mocap_files([Path(f) for f in folders])
    if not files:
        raise InputError("no mocap files found", files_label(folders))
    pool = [f for f in files if clip_split(f.name) == "val"] or list(files)
    chosen = np.random.default_rng(seed).permutation(len(pool))[: min(count, len(pool))]
    return [pool[i] for i in sorted(chosen)]


def load_clips(files: Sequence[Path]) -> list:
    """The :class:`flex2anim.data.clips.Clip` of each file."""
    from flex2anim.data.clips import load_clip

    return [load_clip(f) for f in files]


def setting_samples(clips: Sequence, views: int, noise: bool, moving: bool, config: EvalConfig) -> list[Sample]:
    """One seeded sample per clip for one setting, as numpy dicts (``flex2anim.data`` keys)."""
    from flex2anim.data.dataset import make_validation_batches

    batches = make_validation_batches(
        clips, views=views, noise=NOISE_LEVEL if noise else 0.0, moving=moving, batch_size=len(clips),
        num_samples=len(clips), window=config.frames, fps=config.fps, seed=config.seed, split="all",
    )
    return [
        {key: value[i].numpy() if isinstance(value, torch.Tensor) else np.asarray(value[i]) for key, value in batch.items()}
        for batch in batches
        for i in range(len(batch["view_mask"]))
    ]


def _with_pixels(sample: Sample, pixels: np.ndarray, **changed: np.ndarray) -> Sample:
    """The sample with its detected keypoints moved to ``(K, T, N, 2)`` ``pixels`` (missing ones
    stay at 0) and the ``changed`` camera keys; the network inputs are left out (they no longer match)."""
    joints = np.asarray(sample["keypoints_px"], dtype=np.float64).copy()
    seen = joints[..., 2] > 0
    joints[..., :2] = np.where(seen[..., None], pixels, 0.0)
    out = {key: value for key, value in sample.items() if key != "inputs"}
    return {**out, "keypoints_px": joints, **changed}


def with_centred_principal_points(sample: Sample) -> Sample:
    """The sample as cameras with their principal points at the image centre would see it: every
    detected keypoint shifted by (centre - principal point), pixels (an exact change of the projection)."""
    size = np.asarray(sample["image_size"], dtype=np.float64)
    shift = size / 2.0 - np.asarray(sample["principal_px"], dtype=np.float64)  # (K, 2)
    pixels = np.asarray(sample["keypoints_px"], dtype=np.float64)[..., :2] + shift[:, None, None]
    return _with_pixels(sample, pixels, principal_px=size / 2.0)


def without_zoom(sample: Sample) -> Sample:
    """The sample as cameras that keep their first frame's focal length would see it: every detected
    keypoint scaled about the principal point by ``f_0 / f_t`` (an exact change of the projection:
    the camera poses are unchanged)."""
    focal = np.asarray(sample["focal_px"], dtype=np.float64)  # (K, T)
    principal = np.asarray(sample["principal_px"], dtype=np.float64)[:, None, None]  # (K, 1, 1, 2)
    ratio = (focal[:, :1] / focal)[..., None, None]
    pixels = principal + (np.asarray(sample["keypoints_px"], dtype=np.float64)[..., :2] - principal) * ratio
    return _with_pixels(sample, pixels, focal_px=np.broadcast_to(focal[:, :1], focal.shape).copy())


def run_mocap_evaluation(
    clips: Sequence,
    methods: Sequence[MethodSpec],
    config: EvalConfig,
    progress: Callable[[str], None] | None = None,
) -> list[MetricRow]:
    """All settings of ``config`` on ``clips``; rows ordered by setting, then view count, then method."""
    rows: list[MetricRow] = []
    for noise in config.noise:
        for moving in config.moving:
            for views in config.views:
                if progress is not None:
                    progress(f"K={views}, {'noisy' if noise else 'exact'} 2D, {'moving' if moving else 'static'} cameras")
                samples = setting_samples(clips, views, noise, moving, config)
                rows += evaluate_setting(samples, methods, views, noise, moving, config.seed)
    return rows
