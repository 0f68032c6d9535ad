"""Check mocap frame rates against physics and human timing, per dataset.

    python benchmarks/mocap_frame_rates.py ../shared/data/cmu_daz [more folders]

Only gravity and human timing fix a clip's time scale (every kinematic quantity scales with
the assumed rate).  For each dataset (parent folder), at the ``Frame Time`` rate and at the
loader's rate (:func:`flex2anim.mocap.clip_frame_rate`), it prints medians over its clips of:

* ``flight g``: the vertical acceleration (m/s²) of the centre of mass (a segment-mass
  approximation) in jumps (no foot within 3 cm of its floor for 0.1–1 s at the header rate,
  the centre of mass rising at least 2 cm), from a parabola fit — it must be -9.81;
* ``below -g``: the share of frames with a foot on the floor whose centre-of-mass acceleration
  (0.1 s Savitzky-Golay) is below -9.81 m/s², which the floor cannot cause;
* ``cycle``: the strongest period (s) of the summed foot speeds (autocorrelation, 0.15–2 s) and
  ``first``, its first peak — step timing, to compare with cadences and music tempi;
* ``spin``: the 99th percentile of the root's yaw rate (turns/s, 0.25 s mean).
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.ndimage import uniform_filter1d
from scipy.signal import find_peaks, savgol_filter

from exporters.bvh import read_bvh
from flex2anim.data.contacts import floor_levels
from flex2anim.mocap import clip_frame_rate, find_mocap_files, retarget_bvh
from flex2anim.rotations import quat_to_matrix
from flex2anim.skeleton import ANKLE_JOINTS, FOOT_JOINTS, POINT_NAMES

GRAVITY = 9.81  # m/s²
#: (point a, point b, body-mass fraction): segments at the midpoint of a and b (about de Leva's).
SEGMENTS = (
    ("Hips", "Spine1", 0.50), ("Head", "HeadTop", 0.08),
    ("LeftUpLeg", "LeftLeg", 0.10), ("LeftLeg", "LeftFoot", 0.045), ("LeftFoot", "LeftToeBase", 0.015),
    ("RightUpLeg", "RightLeg", 0.10), ("RightLeg", "RightFoot", 0.045), ("RightFoot", "RightToeBase", 0.015),
    ("LeftArm", "LeftForeArm", 0.028), ("LeftForeArm", "LeftHand", 0.016), ("LeftHand", "LeftHandEnd", 0.006),
    ("RightArm", "RightForeArm", 0.028), ("RightForeArm", "RightHand", 0.016), ("RightHand", "RightHandEnd", 0.006),
)


def com_height(points: np.ndarray) -> np.ndarray:
    """``(T,)`` approximate centre-of-mass height (m) of ``(T, P, 3)`` canonical points."""
    index = POINT_NAMES.index
    total = sum(w for *_, w in SEGMENTS)
    return sum(w * (points[:, index(a), 1] + points[:, index(b), 1]) / 2 for a, b, w in SEGMENTS) / total


def grounded(points: np.ndarray, height: float = 0.03) -> np.ndarray:
    """``(T,)`` whether a toe base or an ankle is within ``height`` m of its floor level."""
    toe_floor, ankle_floor = floor_levels(points)
    toes = points[:, list(FOOT_JOINTS), 1] - toe_floor < height
    ankles = points[:, list(ANKLE_JOINTS), 1] - ankle_floor < height
    return (toes | ankles).any(axis=1)


def flight_accelerations(com: np.ndarray, down: np.ndarray, rate: float, frames: tuple[int, int]) -> list[float]:
    """Fitted vertical accelerations (m/s²) of the jumps: flight phases of ``frames`` (min, max)
    frames in which the centre of mass rises at least 2 cm above both its take-off and landing
    heights (sitting, climbing and floor-level noise are not jumps)."""
    edges = np.flatnonzero(np.diff(np.r_[0, (~down).astype(int), 0]))
    out = []
    for start, stop in zip(edges[::2], edges[1::2]):
        arc = com[start:stop]
        if frames[0] <= stop - start <= frames[1] and arc.max() - max(arc[0], arc[-1]) >= 0.02:
            t = np.arange(start, stop) / rate
            out.append(2.0 * float(np.polyfit(t, arc, 2)[0]))
    return out


def step_periods(points: np.ndarray, rate: float) -> tuple[float, float]:
    """(strongest, first) autocorrelation period (s) of the summed foot speeds, 0.15–2 s."""
    feet = [POINT_NAMES.index(n) for n in ("LeftFoot", "RightFoot")]
    speed = np.linalg.norm(np.diff(points[:, feet], axis=0), axis=-1).sum(axis=1)
    speed = speed - speed.mean()
    corr = np.correlate(speed, speed, "full")[len(speed) - 1:]
    low, high = int(0.15 * rate), int(2.0 * rate)
    peaks, props = find_peaks(corr[low:high] / corr[0], height=0.05)
    if not len(peaks):
        return float("nan"), float("nan")
    return (peaks[np.argmax(props["peak_heights"])] + low) / rate, (peaks[0] + low) / rate


def measure_clip(path) -> dict:
    """Per-clip figures at the header rate and at the loader's rate."""
    bvh = read_bvh(path)
    motion = retarget_bvh(bvh, fps=bvh.fps)[0]
    points = motion.world_points()
    down = grounded(points)
    forward = quat_to_matrix(motion.rotations[:, 0])[:, :, 2]
    yaw = uniform_filter1d(np.unwrap(np.arctan2(forward[:, 0], forward[:, 2])), int(0.25 * bvh.fps))
    row = {"dataset": path.parent.name, "header_fps": bvh.fps, "loader_fps": clip_frame_rate(bvh)}
    for key, rate in (("header", bvh.fps), ("loader", row["loader_fps"])):
        com = com_height(points)
        acc = savgol_filter(com, int(0.1 * rate) | 1, 2, deriv=2) * rate ** 2
        flights = flight_accelerations(com, down, rate, (int(0.1 * bvh.fps), int(1.0 * bvh.fps)))
        cycle, first = step_periods(points, rate)
        row[key] = {
            "flights": flights,
            "below_g": float(np.mean(acc[down] < -GRAVITY)), "cycle_s": cycle, "first_s": first,
            "spin": float(np.percentile(np.abs(np.diff(yaw)), 99) * rate / (2 * np.pi)),
        }
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+")
    args = parser.parse_args()
    rows = [measure_clip(path) for path in find_mocap_files(args.folders)]
    for dataset in sorted({r["dataset"] for r in rows}):
        group = [r for r in rows if r["dataset"] == dataset]
        for key in ("header", "loader"):
            rates = sorted({round(r[f"{key}_fps"], 3) for r in group})

            def median(name: str, key: str = key, group: list = group) -> float:
                return float(np.nanmedian([r[key][name] for r in group]))

            flights = [a for r in group for a in r[key]["flights"]]
            flight_g = f"{np.median(flights):6.1f}" if flights else "   n/a"
            print(f"{dataset:8s} {len(group):3d} clips @ {key} fps {rates}: flight g {flight_g} m/s² "
                  f"({len(flights)} jumps), below -g {100 * median('below_g'):5.2f} %, cycle {median('cycle_s'):.3f} s, "
                  f"first {median('first_s'):.3f} s, spin p99 {median('spin'):.2f} turns/s")


if __name__ == "__main__":
    main()
