"""File formats for `flex2anim.motion.Motion`: BVH, glTF/GLB, NPZ/JSON.

Exporters know nothing of the network: they take a `Motion` and write a file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from flex2anim.errors import InputError

#: Motion file suffixes :func:`write_motion` knows.
MOTION_SUFFIXES: tuple[str, ...] = (".bvh", ".glb", ".gltf", ".npz", ".json")


def write_motion(motion: Any, path: str | Path, **options: Any) -> None:
    """Write ``motion`` (a `flex2anim.motion.Motion`) in the format named by ``path``'s suffix.

    ``.bvh``: :func:`exporters.bvh.write_bvh` (option ``units``); ``.glb``/``.gltf``:
    :func:`exporters.gltf.write_gltf` (``per_camera``, ``camera_poses``, ``focal``, ``image_sizes``);
    ``.npz``/``.json``: :func:`exporters.npz.write_npz`/:func:`exporters.npz.write_json`
    (``image_sizes``, ``image_size_estimated``).
    """
    suffix = Path(path).suffix.lower()
    if suffix == ".bvh":
        from exporters.bvh import write_bvh

        write_bvh(motion, path, **options)
    elif suffix in (".glb", ".gltf"):
        from exporters.gltf import write_gltf

        write_gltf(motion, path, **options)
    elif suffix == ".npz":
        from exporters.npz import write_npz

        write_npz(motion, path, **options)
    elif suffix == ".json":
        from exporters.npz import write_json

        write_json(motion, path, **options)
    else:
        raise InputError(f"unknown motion format {suffix or '(no suffix)'!r}; use one of {', '.join(MOTION_SUFFIXES)}", path)
