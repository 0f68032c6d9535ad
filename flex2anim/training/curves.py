"""Learning-curve plot from a run's ``metrics.jsonl``."""

from __future__ import annotations

import json
from pathlib import Path

from flex2anim.atomic import atomic_write


def read_metrics(path: str | Path) -> list[dict]:
    """The records of a ``metrics.jsonl`` file (one JSON object per line)."""
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    return [json.loads(line) for line in lines if line.strip()]


def plot_learning_curve(metrics_path: str | Path, png_path: str | Path) -> None:
    """Write a PNG: training losses (log scale) and validation MPJPE (mm) against the step."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    records = read_metrics(metrics_path)
    train = [r for r in records if r.get("split") == "train"]
    val = [r for r in records if r.get("split") == "val"]
    figure, (left, right) = plt.subplots(1, 2, figsize=(11, 4), dpi=100)
    for key in ("total", "position", "adversarial", "discriminator"):
        points = [(r["step"], r[key]) for r in train if key in r and r[key] > 0]
        if points:
            left.plot(*zip(*points), label=key, linewidth=1)
    left.set_yscale("log")
    left.set_xlabel("step")
    left.set_title("training losses")
    left.legend()
    sources = sorted({k[6:-6] for r in val for k in r if k.startswith("mpjpe_") and k.endswith("_noisy")})
    lines = [("mpjpe_clean", "4 views, noise-free 2D"), ("mpjpe_noisy", "4 views, noisy 2D")]
    lines += [(f"mpjpe_{s}_noisy", f"{s}: 4 views, noisy 2D") for s in sources]
    for key, label in lines:
        points = [(r["step"], r[key]) for r in val if key in r]
        if points:
            right.plot(*zip(*points), marker="o", label=label)
    right.set_xlabel("step")
    right.set_ylabel("MPJPE (mm, protocol #1)")
    right.set_title("validation (held-out clips; mean over sources)")
    right.grid(alpha=0.3)
    if val:
        right.legend()
    figure.tight_layout()
    with atomic_write(png_path, "wb") as handle:
        figure.savefig(handle, format="png")
    plt.close(figure)
