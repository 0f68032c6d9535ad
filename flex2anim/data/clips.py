"""Mocap clips for training: loading, one-file cache, train/validation split.

A :class:`Clip` is a mocap motion on the canonical skeleton (``flex2anim.skeleton``) with its
floor moved to ``y = 0`` and its foot contacts labelled (:mod:`flex2anim.data.contacts`).

Cache: loading and retargeting ~1,200 BVH files takes minutes, so :func:`build_clip_cache`
keeps all clips in ONE compressed ``.npz`` in the cache folder (``$FLEX2ANIM_CACHE`` or
``~/.cache/flex2anim``), named by a hash of every file's resolved path, modification time and
size, :data:`CACHE_VERSION`, the contact thresholds and the source of every project module this
one imports, directly or not (BVH reader, mocap, retargeting, skeleton, rotations, kinematics,
contacts, ...: found by reading the imports, :func:`loading_sources`): any change to the files,
the options or that code builds a new one.

Split: a clip is in the validation split when the first 8 hex digits of the SHA-1 of its file
name (not the folder), read as a fraction of ``2**32``, are below ``val_fraction`` (5 %):
deterministic, independent of the folder and of which other clips exist.
"""

from __future__ import annotations

import ast
import hashlib
import importlib.util
import logging
import multiprocessing
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from flex2anim import __version__
from flex2anim.atomic import atomic_write
from flex2anim.data.contacts import ContactThresholds, floor_levels, foot_contacts
from flex2anim.errors import InputError, files_label
from flex2anim.motion import Motion
from flex2anim.retarget import to_canonical_lengths
from flex2anim.skeleton import DEFAULT_BONE_LENGTHS, NUM_JOINTS, Skeleton

#: Bump when the cached content changes meaning (floor, contacts, retargeting).
CACHE_VERSION = 1
DEFAULT_VAL_FRACTION = 0.05
_LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class Clip:
    """One mocap clip on the canonical skeleton.

    Attributes:
        name: the source file name (the split key).
        rotations: ``(N, J, 4)`` float32 local XYZW quaternions (joint 0 = root in the world).
        root_positions: ``(N, 3)`` float32 world root positions, metres, Y up, floor at ``y = 0``.
        fps: frames per second.
        bone_lengths: ``(NUM_BONES,)`` the clip's own bone lengths, metres.
        contacts: ``(N, 2)`` float32 left/right foot contacts in {0, 1}.
    """

    name: str
    rotations: np.ndarray
    root_positions: np.ndarray
    fps: float
    bone_lengths: np.ndarray
    contacts: np.ndarray

    @property
    def num_frames(self) -> int:
        return int(self.rotations.shape[0])


def clip_from_motion(name: str, motion: Motion, thresholds: ContactThresholds = ContactThresholds()) -> Clip:
    """A :class:`Clip` from a canonical-topology :class:`Motion`.

    The motion is first put on the symmetric canonical skeleton with its own (symmetrised)
    bone lengths (``retarget.to_canonical_lengths``), the skeleton training FK uses; the floor
    (toe-base floor level, :func:`contacts.floor_levels`) is moved to ``y = 0`` and the foot
    contacts are labelled on that skeleton's FK.
    """
    if motion.skeleton.num_joints != NUM_JOINTS:
        raise ValueError(f"{name}: expected the canonical {NUM_JOINTS}-joint skeleton")
    motion = to_canonical_lengths(motion)
    points = motion.world_points()
    floor, _ = floor_levels(points, thresholds.floor_percentile)
    root = motion.root_positions - np.array([0.0, floor, 0.0])
    points = points - np.array([0.0, floor, 0.0])
    contacts = foot_contacts(points, motion.fps, thresholds) if motion.num_frames > 1 else np.zeros((1, 2))
    return Clip(
        name=name,
        rotations=motion.rotations.astype(np.float32),
        root_positions=root.astype(np.float32),
        fps=float(motion.fps),
        bone_lengths=motion.skeleton.bone_lengths(),
        contacts=contacts.astype(np.float32),
    )


def load_clip(path: str | Path) -> Clip:
    """Load one mocap file (BVH, optionally gzipped) as a :class:`Clip`."""
    from flex2anim.mocap import load_mocap_motion

    return clip_from_motion(Path(path).name, load_mocap_motion(path))


def default_cache_dir() -> Path:
    """``$FLEX2ANIM_CACHE`` or ``~/.cache/flex2anim``."""
    return Path(os.environ.get("FLEX2ANIM_CACHE") or Path.home() / ".cache" / "flex2anim")


_PROJECT_PACKAGES = ("flex2anim", "exporters")


def _module_file(name: str) -> Path | None:
    """The source file of project module ``name`` (found without importing it), or ``None`` when
    ``name`` is not a module (e.g. a function imported from one)."""
    spec = importlib.util.find_spec(name.split(".")[0])
    if spec is None or not spec.submodule_search_locations:
        return None
    base = Path(next(iter(spec.submodule_search_locations))).joinpath(*name.split(".")[1:])
    for path in (base / "__init__.py", base.with_suffix(".py")):
        if path.is_file():
            return path
    return None


def _imported_modules(tree: ast.Module) -> set[str]:
    """Project modules named by the ``import`` statements anywhere in ``tree`` (absolute imports)."""
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return {n for n in names if n.split(".")[0] in _PROJECT_PACKAGES}


def loading_sources(module: str = __name__) -> list[Path]:
    """The source files of ``module`` and of every project module it imports, transitively (with
    their packages' ``__init__``), sorted: the code whose change may change a loaded clip."""
    seen: dict[str, Path] = {}
    pending = [module]
    while pending:
        name = pending.pop()
        parts = name.split(".")
        for prefix in (".".join(parts[:i]) for i in range(1, len(parts) + 1)):
            if prefix in seen:
                continue
            path = _module_file(prefix)
            if path is None:
                continue
            seen[prefix] = path
            pending.extend(_imported_modules(ast.parse(path.read_bytes())))
    return sorted(set(seen.values()))


def _code_digest() -> bytes:
    """SHA-1 of the sources of :func:`loading_sources`."""
    digest = hashlib.sha1()
    for path in loading_sources():
        digest.update(path.read_bytes())
    return digest.digest()


def cache_key(paths: Sequence[Path], thresholds: ContactThresholds = ContactThresholds()) -> str:
    """Hex digest of the files' resolved paths, mtimes and sizes, the package and cache versions,
    the contact ``thresholds`` and the source of the loading code (:func:`loading_sources`)."""
    digest = hashlib.sha1(f"flex2anim {__version__} clips v{CACHE_VERSION} {thresholds!r}".encode())
    digest.update(_code_digest())
    for path in sorted(Path(p).resolve() for p in paths):
        stat = path.stat()
        digest.update(f"\n{path}\t{stat.st_mtime_ns}\t{stat.st_size}".encode())
    return digest.hexdigest()[:20]


def _load_or_none(path: Path) -> Clip | None:
    try:
        return load_clip(path)
    except (InputError, ValueError, OSError) as error:
        _LOG.warning("skipping %s: %s", path, error)
        return None


def build_clip_cache(
    folders: Iterable[str | Path],
    cache_dir: str | Path | None = None,
    workers: int | None = None,
    progress: bool = True,
) -> list[Clip]:
    """All mocap clips found in ``folders``, from the cache or loaded (and cached) now.

    Args:
        folders: folders (searched recursively by ``flex2anim.mocap.find_mocap_files``) or files.
        cache_dir: the cache folder (default :func:`default_cache_dir`).
        workers: loader processes (default: the CPU count, at most 8; 1 = no pool; a few
            files are always loaded in this process).
        progress: show a tqdm progress bar while building.

    Returns:
        the clips, sorted by file path.  Files that fail to load are skipped with a warning.

    Raises:
        InputError: when no mocap file is found.
    """
    from flex2anim.mocap import find_mocap_files

    folders = [Path(f) for f in folders]
    paths = sorted(Path(p).resolve() for p in find_mocap_files(folders))
    if not paths:
        raise InputError("no mocap files found", files_label(folders))
    cache_path = Path(cache_dir or default_cache_dir()) / f"clips-{cache_key(paths)}.npz"
    if cache_path.exists():
        return load_clip_file(cache_path)
    workers = workers or min(os.cpu_count() or 1, 8)
    bar_options = {"total": len(paths), "desc": "loading mocap", "unit": "clip", "disable": not progress}
    if workers > 1 and len(paths) > 4 * workers:
        with multiprocessing.get_context("spawn").Pool(workers) as pool:
            loaded = list(tqdm(pool.imap(_load_or_none, paths, chunksize=4), **bar_options))
    else:
        loaded = [_load_or_none(p) for p in tqdm(paths, **bar_options)]
    clips = [c for c in loaded if c is not None]
    if not clips:
        raise InputError("no mocap file could be loaded", files_label(folders))
    save_clip_file(clips, cache_path)
    return clips


def save_clip_file(clips: Sequence[Clip], path: str | Path) -> None:
    """Write clips to one compressed ``.npz`` (frames concatenated, with offsets)."""
    offsets = np.cumsum([0] + [c.num_frames for c in clips])
    with atomic_write(path, "wb") as handle:
        np.savez_compressed(
            handle,
            names=np.array([c.name for c in clips]),
            fps=np.array([c.fps for c in clips]),
            bone_lengths=np.stack([c.bone_lengths for c in clips]),
            offsets=offsets,
            rotations=np.concatenate([c.rotations for c in clips]).astype(np.float32),
            root_positions=np.concatenate([c.root_positions for c in clips]).astype(np.float32),
            contacts=np.concatenate([c.contacts for c in clips]).astype(np.uint8),
        )


def load_clip_file(path: str | Path) -> list[Clip]:
    """Clips written by :func:`save_clip_file`."""
    with np.load(path) as data:
        offsets = data["offsets"]
        rotations, roots, contacts = data["rotations"], data["root_positions"], data["contacts"]
        return [
            Clip(
                name=str(name),
                rotations=rotations[a:b],
                root_positions=roots[a:b],
                fps=float(fps),
                bone_lengths=lengths,
                contacts=contacts[a:b].astype(np.float32),
            )
            for name, fps, lengths, a, b in zip(data["names"], data["fps"], data["bone_lengths"], offsets[:-1], offsets[1:])
        ]


def clip_split(name: str, val_fraction: float = DEFAULT_VAL_FRACTION) -> str:
    """``"val"`` or ``"train"`` for a clip's file name (see the module docstring)."""
    fraction = int(hashlib.sha1(Path(name).name.encode()).hexdigest()[:8], 16) / 2**32
    return "val" if fraction < val_fraction else "train"


def split_clips(clips: Sequence[Clip], split: str, val_fraction: float = DEFAULT_VAL_FRACTION) -> list[Clip]:
    """The clips of one split (``"train"``, ``"val"``, or ``"all"``)."""
    if split not in ("train", "val", "all"):
        raise ValueError(f"split must be 'train', 'val' or 'all', got {split!r}")
    return [c for c in clips if split == "all" or clip_split(c.name, val_fraction) == split]


def synthetic_clip(rng: np.random.Generator, frames: int = 120, fps: float = 30.0, name: str = "synthetic") -> Clip:
    """A random smooth motion (for tests and benchmarks without mocap data): each joint swings
    with a few random sinusoids (up to ~0.5 rad), the root walks at ~1 m/s with a random heading."""
    times = np.arange(frames)[:, None, None] / fps
    freq = rng.uniform(0.3, 2.0, (1, NUM_JOINTS, 3))
    phase = rng.uniform(0.0, 2.0 * np.pi, (1, NUM_JOINTS, 3))
    amplitude = rng.uniform(0.0, 0.5, (1, NUM_JOINTS, 3))
    rotvec = amplitude * np.sin(2.0 * np.pi * freq * times + phase)
    rotvec[:, 0] = [0.0, rng.uniform(0, 2 * np.pi), 0.0] + 0.1 * rotvec[:, 0]
    rotations = Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_quat().reshape(frames, NUM_JOINTS, 4)
    heading = rng.uniform(0.0, 2.0 * np.pi)
    walk = np.arange(frames) / fps * rng.uniform(0.0, 1.5)
    root = np.stack([walk * np.sin(heading), 0.95 + 0.02 * np.sin(walk * 6.0), walk * np.cos(heading)], axis=-1)
    motion = Motion(Skeleton.from_bone_lengths(DEFAULT_BONE_LENGTHS), rotations, root, fps)
    return clip_from_motion(name, motion)

