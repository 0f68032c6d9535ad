"""Light paths never import torch: BVH/NPZ export and import, FK on numpy, `flex2anim inspect`."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "pose2sim_balancing.json"


def _loaded_heavy_modules(code: str) -> str:
    """Run ``code`` in a fresh interpreter; return the heavy modules it ended up importing."""
    script = code + "\nimport sys\nprint('heavy:', *(m for m in ('torch', 'roma') if m in sys.modules))\n"
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    return result.stdout.splitlines()[-1].removeprefix("heavy:").strip()


def test_bvh_and_npz_round_trip_without_torch(tmp_path: Path) -> None:
    code = f"""
import numpy as np
from exporters import write_motion
from exporters.bvh import read_bvh
from exporters.npz import read_motion_npz
from flex2anim.motion import Motion
from flex2anim.skeleton import NUM_JOINTS, Skeleton
rotations = np.tile([0.0, 0.0, 0.0, 1.0], (3, NUM_JOINTS, 1))
motion = Motion(Skeleton.from_bone_lengths(), rotations, np.zeros((3, 3)), 30.0)
write_motion(motion, {str(tmp_path / 'a.bvh')!r})
write_motion(motion, {str(tmp_path / 'a.npz')!r})
assert read_bvh({str(tmp_path / 'a.bvh')!r}).global_positions(end_sites=True).shape == (3, 26, 3)
read_motion_npz({str(tmp_path / 'a.npz')!r})
assert motion.world_points().shape == (3, 26, 3)
"""
    assert _loaded_heavy_modules(code) == ""


def test_inspect_without_torch() -> None:
    code = f"""
from flex2anim.cli import main
try:
    main(['inspect', {str(EXAMPLE)!r}])
except SystemExit as exit_:
    assert not exit_.code
"""
    assert _loaded_heavy_modules(code) == ""
