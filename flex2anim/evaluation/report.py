"""Evaluation tables: rows of metrics to JSON and Markdown."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

from flex2anim.atomic import atomic_write

#: Metric key -> (column title, unit, decimals), in table order.
COLUMNS: dict[str, tuple[str, str, int]] = {
    "mpjpe": ("MPJPE", "mm", 1),
    "pa_mpjpe": ("PA-MPJPE", "mm", 1),
    "n_mpjpe": ("N-MPJPE", "mm", 1),
    "accel": ("Accel", "mm/frame²", 2),
    "bone": ("Bone err", "mm", 1),
    "asym": ("L/R asym", "mm", 1),
    "skate": ("Foot skate", "cm/frame", 2),
    "contact_f1": ("Contact F1", "", 3),
    "cam_rot": ("Cam rot err", "deg", 2),
    "focal": ("Focal err", "%", 1),
    "missing": ("Missing", "%", 1),
    "fps": ("Speed", "frames/s", 0),
}


@dataclass(frozen=True)
class MetricRow:
    """The metrics of one method in one setting.

    Attributes:
        method: the method's name.
        views: number of camera views K.
        noise: detector noise on the 2D keypoints.
        moving: moving (True) or static cameras.
        values: metric key (:data:`COLUMNS`) -> value; NaN = not applicable.
    """

    method: str
    views: int
    noise: bool
    moving: bool
    values: dict[str, float] = field(default_factory=dict)

    @property
    def setting(self) -> str:
        return f"{'noisy' if self.noise else 'exact'} 2D, {'moving' if self.moving else 'static'} cameras"


def format_value(value: float, decimals: int) -> str:
    """A table cell: ``–`` for NaN / missing, else fixed decimals."""
    if value is None or not math.isfinite(value):
        return "–"
    return f"{value:.{decimals}f}"


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A GitHub Markdown table (first column left-aligned, the others right-aligned)."""
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join([":---"] + ["---:"] * (len(headers) - 1)) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def rows_to_markdown(rows: Sequence[MetricRow]) -> str:
    """One Markdown table per setting (detector noise x camera motion); rows: method and K."""
    headers = ["Method", "K"] + [f"{title} ({unit})" if unit else title for title, unit, _ in COLUMNS.values()]
    parts = []
    for setting in dict.fromkeys(r.setting for r in rows):
        chosen = [r for r in rows if r.setting == setting]
        body = [
            [r.method, str(r.views)] + [format_value(r.values.get(k, math.nan), d) for k, (_, _, d) in COLUMNS.items()]
            for r in sorted(chosen, key=lambda r: r.views)
        ]
        parts.append(f"**{setting[0].upper()}{setting[1:]}**\n\n" + markdown_table(headers, body))
    return "\n\n".join(parts)


def summary_markdown(rows: Sequence[MetricRow], metric: str = "mpjpe") -> str:
    """A pivot table of one metric: rows method x setting, columns the view counts."""
    views = sorted({r.views for r in rows})
    title, unit, decimals = COLUMNS[metric]
    body = []
    for setting in dict.fromkeys(r.setting for r in rows):
        for method in dict.fromkeys(r.method for r in rows if r.setting == setting):
            cells = {r.views: r.values.get(metric, math.nan) for r in rows if r.setting == setting and r.method == method}
            body.append([method, setting] + [format_value(cells.get(k, math.nan), decimals) for k in views])
    return f"**{title} ({unit}) by number of views**\n\n" + markdown_table(["Method", "Setting"] + [f"K={k}" for k in views], body)


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_clean(v) for v in value]
    return value


def write_report(
    path_stem: str | Path,
    rows: Sequence[MetricRow],
    metadata: dict[str, Any],
    title: str,
    extra: dict[str, tuple[list[dict[str, Any]], str]] | None = None,
) -> tuple[Path, Path]:
    """Write ``<stem>.json`` (rows + metadata; NaN as null) and ``<stem>.md``; return both paths.

    ``extra`` maps a section title to ``(JSON records, Markdown text)`` appended to both files.
    """
    stem = Path(path_stem)
    json_path, md_path = stem.with_suffix(".json"), stem.with_suffix(".md")
    extra = extra or {}
    payload = {
        "metadata": metadata,
        "units": {k: u for k, (_, u, _) in COLUMNS.items()},
        "rows": [asdict(r) for r in rows],
        **{name: records for name, (records, _) in extra.items()},
    }
    with atomic_write(json_path, "w") as handle:
        json.dump(_clean(payload), handle, indent=1, ensure_ascii=False)
        handle.write("\n")
    with atomic_write(md_path, "w") as handle:
        handle.write(f"# {title}\n\n{summary_markdown(rows)}\n\n{rows_to_markdown(rows)}\n")
        for name, (_, text) in extra.items():
            handle.write(f"\n## {name}\n\n{text}\n")
    return json_path, md_path
