"""Motion-capture clips (BVH) on the canonical skeleton.

``load_mocap_motion`` reads a ``.bvh``/``.bvh.gz`` file, maps its skeleton onto the canonical
one (:mod:`flex2anim.retarget`) and returns a :class:`~flex2anim.motion.Motion` whose skeleton
has the canonical topology and the *source's* bone geometry, so that its FK reproduces the
source's mapped joint positions.  :func:`flex2anim.retarget.to_canonical_lengths` then swaps in
a symmetric canonical skeleton for training.
"""

from __future__ import annotations

import gzip
import hashlib
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from exporters.bvh import BvhData, forward_kinematics_varying, read_bvh
from flex2anim.errors import InputError
from flex2anim.motion import Motion
from flex2anim.retarget import (
    RetargetPreset,
    Retargeting,
    build_retargeting,
    retarget_rotations,
    select_preset,
    source_point_positions,
)
from flex2anim.rotations import matrix_to_quat, quat_make_continuous
from flex2anim.skeleton import POINT_NAMES, Skeleton

MOCAP_SUFFIXES = (".bvh", ".bvh.gz")

#: Clips whose ``Frame Time`` is wrong: ``(frames, SHA-256 of the decompressed BVH text)`` →
#: true frame rate (Hz).  The 28 acRNN salsa clips of ``cmu_daz`` (CMU subjects 60/61,
#: ``acrnn/salsa/NN.bvh.gz``; the hashes are those of its ``acrnn/clips.tsv``) say 120 fps
#: but were captured at 60 fps (evidence: docs/mocap.md, "Frame rates").
FRAME_RATE_OVERRIDES: dict[tuple[int, str], float] = dict.fromkeys((
    (2243, "e54cdd79f5457acf8d28b59391f6d197be15d7eb0e715672f42b9791713813e4"),  # salsa/01
    (2102, "cf51b63c0a2e6d774bf5b08e1d57908fad3ad9b30eda70ba6ea7e141040047ba"),  # salsa/02
    (1831, "361ae3b34365e679421a300c8f52d0ab5a2e516347f7a641e113c2c5a9f272e8"),  # salsa/03
    (1872, "af9684a55b0c58ff1f63022a66599a8af4f9a969a15a91df1c59c740d5461202"),  # salsa/04
    (1679, "f365536b557dabec988d99a95e18bc242c291f5941b1c988af85a0a92506de92"),  # salsa/05
    (1773, "e177a090162874bd6a240ab2cc55ba464e13f8eddb72ae08b6896dd5a77d634c"),  # salsa/06
    (2072, "41f3e9fb7bcd390ff9d4cba9eca726d0b9feb637b85d1036fddc9a29ea82dbae"),  # salsa/07
    (2576, "5ee80e5fa1f637b16e2efa965904626ae47f56ad3c18706ad63cd8e6e5796493"),  # salsa/09
    (1198, "104916ea9b675440877967a885d80b886fa7370b85c393a59944711b16f787b7"),  # salsa/10
    (2109, "49fe88d86b5414f5ca277f2986514a289080c15bb6bf644c66b01f4a05b2682e"),  # salsa/11
    (1691, "3bd910f9b2ea9a7837584dba95d83e96894a524976cb2047ce438370f18bb7ed"),  # salsa/12
    (2272, "4a6c59246da5546fcb84e7a40e24a1dc8b60283d71df252443c1d3cfdd0fe701"),  # salsa/13
    (1950, "507ae5861813fd7f5330cb78f310fe69323b3009867d24a6b135b6a9e6b36f36"),  # salsa/14
    (2141, "a0796288a4c17d75c0053a23d9bf57ef07c578780e823509d3256fb40694e120"),  # salsa/15
    (2243, "fa1fe3453387f46b294721bc8f32066028a1c68ac9661b83da3e2d335b5fd972"),  # salsa/16
    (2102, "6c3c74ac6f44c7b4591b0121e4fbdafff30d3287a8ec3292dd02a862a12afd4f"),  # salsa/17
    (1831, "126b9d6c262db94a931fdea2762cca27ce046f4b2183d4cecefeb1dd6d12aa86"),  # salsa/18
    (1872, "a867a6d5e18057718ab8a928bc6189cb3ef03ba022cca5d862954c9313c7dede"),  # salsa/19
    (1679, "4e2e1a1b4163cadb49c5832a02591f5185dcbb5bf9d04f81998d813efce955fa"),  # salsa/20
    (1773, "a31877b03ecd5aff9ca7ffb148ebbfb434e2d2359f3e97f448e9f9c8b371fd79"),  # salsa/21
    (2072, "558207e76b1cb39e3eab47d4ebb3c91bd390e68fa8f971a558b0369bed929588"),  # salsa/22
    (2576, "0846f255ed9b26baf8a59d50f50761cb703af2558922116d315fa3ceb2121fe3"),  # salsa/24
    (1198, "cc96d1f48b9ad4b41f71b2ca7dbd8b73637007271c89cd4f2f43383257bddcec"),  # salsa/25
    (2109, "0a4c63f87b30b8134647b47278c427a6dfaf3c513a05eac6fb5e4374d84a33fa"),  # salsa/26
    (1691, "1990cbc19364fbc869feb64d23e01d3163f58c9f68b5a8831b0305615db8edaf"),  # salsa/27
    (2272, "4f9cefe6d10402feaf59ce45b25617430d7643d81a4a0ed20ce31a740521d335"),  # salsa/28
    (1950, "3e6c363427001d89377fb90c6d821cd37694d5775b96d735275c28e950c1d1e1"),  # salsa/29
    (2141, "123025b09d93d331c765cc833cdbe572b46a08a7d3626ce33473e452993bc836"),  # salsa/30
), 60.0)


def find_mocap_files(folders: str | Path | Iterable[str | Path]) -> list[Path]:
    """All ``.bvh`` and ``.bvh.gz`` files under the given folders (recursive), sorted.

    A path that is itself a mocap file is returned as is.

    Raises:
        InputError: for a path that does not exist.
    """
    if isinstance(folders, (str, Path)):
        folders = [folders]
    found: set[Path] = set()
    for folder in map(Path, folders):
        if not folder.exists():
            raise InputError("no such file or folder", folder)
        candidates = [folder] if folder.is_file() else folder.rglob("*")
        found.update(p for p in candidates if p.is_file() and p.name.lower().endswith(MOCAP_SUFFIXES))
    return sorted(found)


def source_skeleton(bvh: BvhData) -> Skeleton:
    """The BVH skeleton (metres) with its clip-mean local translations."""
    return Skeleton(
        joint_names=bvh.joint_names,
        parents=bvh.parents,
        offsets=bvh.local_translations().mean(axis=0),
        end_site_names=tuple(e.name for e in bvh.end_sites),
        end_site_parents=tuple(e.parent for e in bvh.end_sites),
        end_site_offsets=np.stack([e.offset for e in bvh.end_sites]) if bvh.end_sites else np.zeros((0, 3)),
    )


def bvh_sha256(path: str | Path) -> str:
    """SHA-256 (hex) of a BVH file's text, decompressed first for a gzip file."""
    raw = Path(path).read_bytes()
    return hashlib.sha256(gzip.decompress(raw) if raw[:2] == b"\x1f\x8b" else raw).hexdigest()


def clip_frame_rate(bvh: BvhData) -> float:
    """The clip's frame rate (Hz): its :data:`FRAME_RATE_OVERRIDES` entry, else ``1 / Frame Time``.

    Only files whose frame count appears in the table are hashed.
    """
    if any(frames == bvh.num_frames for frames, _ in FRAME_RATE_OVERRIDES):
        return FRAME_RATE_OVERRIDES.get((bvh.num_frames, bvh_sha256(bvh.path)), bvh.fps)
    return bvh.fps


def retarget_bvh(bvh: BvhData, preset: str | RetargetPreset | None = None,
                 fps: float | None = None) -> tuple[Motion, Retargeting, np.ndarray]:
    """Retarget a read BVH clip.

    Args:
        bvh: the read file.
        preset: see :func:`load_mocap_motion`.
        fps: the clip's frame rate (Hz); default :func:`clip_frame_rate`.

    Returns:
        ``(motion, retargeting, source_points)``: the canonical motion, the mapping, and
        ``(F, S + E, 3)`` source joint and end-site positions in the Y-up world (metres).

    Raises:
        InputError: when the skeleton cannot be mapped (e.g. no hips, unknown names).
    """
    if fps is not None and not fps > 0:
        raise ValueError(f"fps must be positive, got {fps!r}")
    skeleton = source_skeleton(bvh)
    positions, global_rot = forward_kinematics_varying(bvh.local_rotations(), bvh.local_translations(), bvh.parents)
    points = source_point_positions(skeleton, global_rot, positions)
    try:
        chosen = select_preset(skeleton, preset)
        retargeting = build_retargeting(skeleton, chosen, global_rot, points)
    except ValueError as error:
        raise InputError(f"cannot map the skeleton onto the canonical one: {error}", bvh.path) from None
    points = points @ retargeting.world.T
    local = retarget_rotations(retargeting, global_rot)
    rotations = quat_make_continuous(matrix_to_quat(local), dim=0)
    hips = retargeting.mapped_points[0]
    motion = Motion(
        skeleton=retargeting.skeleton,
        rotations=rotations,
        root_positions=np.ascontiguousarray(points[:, hips]),
        fps=clip_frame_rate(bvh) if fps is None else float(fps),
    )
    return motion, retargeting, points


def source_mapped_positions(retargeting: Retargeting, source_points: np.ndarray) -> np.ndarray:
    """``(F, J + E, 3)`` source positions of the canonical points (``NaN`` where unmapped)."""
    out = np.full(source_points.shape[:1] + (len(POINT_NAMES), 3), np.nan)
    for canonical, source in retargeting.mapped_points.items():
        out[:, canonical] = source_points[:, source]
    return out


def load_mocap_motion(path: str | Path, units: str | None = None, preset: str | RetargetPreset | None = None,
                      fps: float | None = None) -> Motion:
    """A BVH clip as a canonical-topology :class:`Motion` with the source's bone geometry.

    Args:
        path: a ``.bvh`` or ``.bvh.gz`` file.
        units: the file's length unit (``"m"``, ``"cm"``, ``"mm"``, ``"inch"``, ``"cmu"``);
            detected when ``None``.
        preset: a name in :data:`flex2anim.retarget.PRESETS`, a preset, or ``None`` to pick
            one by the joint names (generic name matching as a fallback).
        fps: the clip's frame rate (Hz); default :func:`clip_frame_rate` (``Frame Time``
            unless :data:`FRAME_RATE_OVERRIDES` knows the file).

    Returns:
        Rotations ``(T, 21, 4)`` local XYZW, root positions ``(T, 3)`` (the source pelvis,
        metres, Y up), and the frame rate.
    """
    return retarget_bvh(read_bvh(path, units=units), preset, fps)[0]
