"""Measure BVH reading, retargeting exactness and canonical-length error on mocap folders.

    python benchmarks/mocap_retarget.py ../shared/data/mocap ../shared/data/cmu_daz [--json per_clip.json]

Prints, per dataset (parent folder: ``bandai``, ``reactidle``; ``cmu_daz`` for its CMU subjects
08–14 and ``indian``, ``martial``, ``salsa`` for its acRNN clips): clip count, median frames,
detected units, the loader's frame rates, the presets picked, median read and read+retarget
times, the max FK error of the retargeted motion against the source's mapped points, and the
MPJPE of ``to_canonical_lengths`` with fitted and with plain symmetrised lengths.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from exporters.bvh import read_bvh
from flex2anim.mocap import find_mocap_files, retarget_bvh, source_mapped_positions
from flex2anim.retarget import symmetric_source_lengths, to_canonical_lengths


def measure_clip(path: Path) -> dict:
    """Timings (s) and errors (m) of one clip."""
    start = time.perf_counter()
    bvh = read_bvh(path)
    read = time.perf_counter()
    motion, retargeting, points = retarget_bvh(bvh)
    retargeted = time.perf_counter()
    source = source_mapped_positions(retargeting, points)
    mapped = ~np.isnan(source[0, :, 0])

    def errors(points_can: np.ndarray) -> np.ndarray:
        return np.linalg.norm(points_can[:, mapped] - source[:, mapped], axis=-1)

    fitted = errors(to_canonical_lengths(motion).world_points())
    plain = errors(to_canonical_lengths(motion, symmetric_source_lengths(motion.skeleton)).world_points())
    return {
        "clip": path.name, "dataset": path.parent.name, "frames": bvh.num_frames, "units": bvh.units,
        "fps": motion.fps, "preset": retargeting.preset.name, "read_s": read - start, "read_retarget_s": retargeted - start,
        "fk_max_m": float(errors(motion.world_points()).max()),
        "mpjpe_fitted_m": float(fitted.mean()), "mpjpe_symmetric_m": float(plain.mean()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--json", type=Path, help="write the per-clip rows here")
    args = parser.parse_args()
    rows = [measure_clip(path) for path in find_mocap_files(args.folders)]
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    for dataset in sorted({r["dataset"] for r in rows}):
        group = [r for r in rows if r["dataset"] == dataset]

        def column(key: str, group: list[dict] = group) -> np.ndarray:
            return np.array([r[key] for r in group])

        print(f"{dataset}: {len(group)} clips, median {np.median(column('frames')):.0f} frames, "
              f"units {sorted(set(r['units'] for r in group))}, fps {sorted(set(round(r['fps'], 3) for r in group))}, "
              f"presets {sorted(set(r['preset'] for r in group))}")
        print(f"  read median {np.median(column('read_s')) * 1e3:.1f} ms; read+retarget median "
              f"{np.median(column('read_retarget_s')) * 1e3:.1f} ms, p95 {np.percentile(column('read_retarget_s'), 95) * 1e3:.1f} ms")
        print(f"  FK vs source, max {column('fk_max_m').max() * 1e3:.2g} mm")
        print(f"  to_canonical_lengths MPJPE: fitted mean {column('mpjpe_fitted_m').mean() * 1e3:.1f} mm "
              f"(worst clip {column('mpjpe_fitted_m').max() * 1e3:.1f}), symmetrised mean "
              f"{column('mpjpe_symmetric_m').mean() * 1e3:.1f} mm")


if __name__ == "__main__":
    main()
