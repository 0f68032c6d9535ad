"""Torch datasets of synthetic multi-view samples from mocap clips.

Typical use::

    clips = build_clip_cache(["../shared/data/mocap/bandai", "../shared/data/mocap/reactidle"])
    train = FlexDataset(clips, split="train", window=64, seed=0, epoch_length=20000)
    loader = make_loader(train, batch_size=32, workers=2)
    for epoch in range(epochs):
        train.set_epoch(epoch)          # new samples every epoch (workers are not persistent)
        for batch in loader: ...        # dict of tensors with a leading batch axis B
    val_batches = make_validation_batches(clips, views=4, noise=1.0)

Sample ``i`` of epoch ``e`` is drawn from ``numpy.random.default_rng([seed, e, i])``, so a
dataset is deterministic given its seed whatever the number of loader workers.  The clip is
chosen with probability proportional to its duration (or in turn with ``cycle_clips``); with
``sources`` (one label per clip) a source is first drawn uniformly, then one of its clips by
duration, so every source gets the same share of samples whatever its size.

Batches (:func:`collate`) pad the view axis to the largest K in the batch; ``view_mask``
``(B, K)`` is True for real views and every loss must ignore the padded ones (their arrays
are zero, their rotations identity, their image size, focal and depth 1).  Keys and shapes
(B leading; units in :func:`flex2anim.data.sample.make_sample` and ``docs/data.md``):

    inputs (B, K, T, 60)         keypoints_px (B, K, T, 19, 3)   image_size (B, K, 2)
    view_mask (B, K) bool        bone_lengths (B, 15)            local_rotations (B, T, 21, 3, 3)
    root_rotations (B, K, T, 3, 3)  root_camera (B, K, T, 3)     root_depth (B, K, T)
    points_camera (B, K, T, 26, 3)  contacts (B, T, 2)           camera_rotations (B, K, T, 3, 3)
    camera_centres (B, K, T, 3)  focal_px (B, K, T)              principal_px (B, K, 2)
    root_world (B, T, 3)         fps (B,)
"""

from __future__ import annotations

from dataclasses import replace
from typing import Sequence

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from flex2anim.data.clips import DEFAULT_VAL_FRACTION, Clip, build_clip_cache, split_clips
from flex2anim.data.sample import VIEW_PROBABILITIES, SampleConfig, make_sample

__all__ = ["FlexDataset", "build_clip_cache", "clips_with_window", "collate", "make_loader", "make_validation_batches",
           "worker_init_fn"]

#: Keys whose padded views are identity rotations / ones instead of zeros.
_IDENTITY_KEYS = ("root_rotations", "camera_rotations")
_ONE_KEYS = ("image_size", "focal_px", "root_depth")
#: Keys with a leading view axis K.
_PER_VIEW_KEYS = frozenset({
    "inputs", "keypoints_px", "image_size", "view_mask", "root_rotations", "root_camera", "root_depth",
    "points_camera", "camera_rotations", "camera_centres", "focal_px", "principal_px",
})


def clips_with_window(clips: Sequence[Clip], window: int, fps: float) -> list[Clip]:
    """The clips that last a window of ``window`` frames at ``fps`` (a shorter one would hold its last
    frame: frozen motion), in order; all of them where none does. The samples are drawn from these."""
    long_enough = [c for c in clips if (c.num_frames - 1) / c.fps >= (window - 1) / fps]
    return long_enough or list(clips)


class FlexDataset(Dataset):
    """Map-style dataset of :func:`make_sample` samples over the clips of one split.

    Clips shorter than a window (at ``fps``) are left out, unless no clip is long enough.

    Args:
        clips: all clips (the split is taken here).
        split: ``"train"``, ``"val"`` or ``"all"`` (by file-name hash, see ``data.clips``).
        window: frames T per sample.
        views: fixed K, or probabilities of K = 1, 2, ...
        noise: detector noise level (0 = exact projections).
        seed: base seed.
        epoch_length: samples per epoch (``len``).
        fps, fps_jitter: target frame rate and its relative jitter.
        moving: probability that a camera moves.
        mirror_prob: probability of a mirrored motion.
        cycle_clips: take clip ``i % len(clips)`` for sample ``i`` instead of a random clip.
        val_fraction: the validation fraction of the split.
        config: a full :class:`SampleConfig` (the arguments above override its fields).
        sources: one source label per clip of ``clips`` for source-balanced sampling.
    """

    def __init__(
        self,
        clips: Sequence[Clip],
        split: str = "train",
        window: int = 64,
        views: int | tuple[float, ...] = VIEW_PROBABILITIES,
        noise: float = 1.0,
        seed: int = 0,
        epoch_length: int = 10000,
        fps: float = 30.0,
        fps_jitter: float = 0.0,
        moving: float = 0.5,
        mirror_prob: float = 0.5,
        cycle_clips: bool = False,
        val_fraction: float = DEFAULT_VAL_FRACTION,
        config: SampleConfig | None = None,
        sources: Sequence[str] | None = None,
    ) -> None:
        if sources is not None and len(sources) != len(clips):
            raise ValueError(f"{len(sources)} source labels for {len(clips)} clips")
        labels = dict(zip(map(id, clips), sources or [""] * len(clips)))
        in_split = split_clips(clips, split, val_fraction)
        if not in_split:
            raise ValueError(f"no clips in split {split!r} (of {len(clips)} clips)")
        self.clips = clips_with_window(in_split, window, fps)
        self.sources = [labels[id(c)] for c in self.clips]
        if epoch_length < 1:
            raise ValueError(f"epoch_length must be positive, got {epoch_length}")
        self.config = replace(
            config or SampleConfig(), window=window, views=views, noise=noise, fps=fps,
            fps_jitter=fps_jitter, moving=moving, mirror_prob=mirror_prob,
        )
        self.seed = seed
        self.epoch = 0
        self.epoch_length = epoch_length
        self.cycle_clips = cycle_clips
        durations = np.array([c.num_frames / c.fps for c in self.clips])
        # Each source gets the same total probability, shared among its clips by duration.
        names, index = np.unique(self.sources, return_inverse=True)
        share = durations / np.bincount(index, weights=durations)[index] / len(names)
        self._cumulative = np.cumsum(share)

    def set_epoch(self, epoch: int) -> None:
        """Draw the samples of another epoch (call before iterating a loader)."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.epoch_length

    def __getitem__(self, index: int) -> dict[str, np.ndarray]:
        if not 0 <= index < self.epoch_length:
            raise IndexError(index)
        rng = np.random.default_rng([self.seed, self.epoch, index])
        if self.cycle_clips:
            clip = self.clips[index % len(self.clips)]
        else:
            clip = self.clips[min(int(np.searchsorted(self._cumulative, rng.random())), len(self.clips) - 1)]
        return make_sample(clip, rng, self.config)


def collate(samples: Sequence[dict[str, np.ndarray]]) -> dict[str, torch.Tensor]:
    """Stack samples into a batch dict of tensors, padding the view axis to the largest K.

    Per-view keys (those with a leading K axis) are padded with zeros, except rotations
    (identity) and ``image_size``/``focal_px``/``root_depth`` (ones); ``view_mask`` is False there.
    """
    if not samples:
        raise ValueError("cannot collate an empty batch")
    max_views = max(len(s["view_mask"]) for s in samples)
    batch: dict[str, torch.Tensor] = {}
    for key in samples[0]:
        arrays = []
        for sample in samples:
            value = np.asarray(sample[key])
            views = len(sample["view_mask"])
            if key in _PER_VIEW_KEYS and views < max_views:
                pad = np.zeros((max_views - views,) + value.shape[1:], dtype=value.dtype)
                if key in _IDENTITY_KEYS:
                    pad[...] = np.eye(3, dtype=value.dtype)
                elif key in _ONE_KEYS:
                    pad[...] = 1
                value = np.concatenate([value, pad])
            arrays.append(value)
        batch[key] = torch.from_numpy(np.stack(arrays))
    return batch



def worker_init_fn(worker_id: int) -> None:
    """DataLoader worker setup: one torch thread, and numpy's global generator seeded from
    torch's per-worker seed (samples themselves use their own per-index generators)."""
    torch.set_num_threads(1)
    np.random.seed(torch.initial_seed() % 2**32)


def make_loader(dataset: FlexDataset, batch_size: int = 32, workers: int = 2, pin_memory: bool = False) -> DataLoader:
    """A DataLoader over ``dataset`` with :func:`collate` and :func:`worker_init_fn`
    (non-persistent workers, so :meth:`FlexDataset.set_epoch` takes effect every epoch)."""
    return DataLoader(
        dataset, batch_size=batch_size, shuffle=False, num_workers=workers, collate_fn=collate,
        worker_init_fn=worker_init_fn, pin_memory=pin_memory, drop_last=True,
        prefetch_factor=4 if workers > 0 else None,
    )


def make_validation_batches(
    clips: Sequence[Clip],
    views: int = 4,
    noise: float = 1.0,
    moving: float | bool = 0.5,
    batch_size: int = 32,
    num_samples: int = 256,
    window: int = 64,
    fps: float = 30.0,
    seed: int = 12345,
    split: str = "val",
    val_fraction: float = DEFAULT_VAL_FRACTION,
) -> list[dict[str, torch.Tensor]]:
    """A fixed, seeded validation set as a list of collated batches.

    Every clip of ``split`` is used in turn (``cycle_clips``), no mirroring and no fps jitter;
    ``moving`` is the probability of a moving camera (``False`` = all static, ``True`` = all
    moving).  The same arguments always give the same batches.
    """
    dataset = FlexDataset(
        clips, split=split, window=window, views=views, noise=noise, seed=seed, epoch_length=num_samples,
        fps=fps, moving=float(moving), mirror_prob=0.0, cycle_clips=True, val_fraction=val_fraction,
    )
    return [
        collate([dataset[i] for i in range(start, min(start + batch_size, num_samples))])
        for start in range(0, num_samples, batch_size)
    ]
