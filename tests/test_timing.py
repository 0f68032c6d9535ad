"""flex2anim.evaluation.timing: one detector's delay behind another's."""

from __future__ import annotations

import numpy as np
import pytest

from flex2anim.evaluation.timing import detector_delay


def _track(times: np.ndarray) -> np.ndarray:
    """``(T, 5, 3)`` pixels of five joints moving smoothly, each its own path, at ``times`` (frames)."""
    phase = np.arange(5)[None, :]
    x = 300 + 80 * np.sin(0.11 * times[:, None] + phase)
    y = 500 + 60 * np.cos(0.07 * times[:, None] + 2 * phase)
    return np.stack([x, y, np.ones_like(x)], axis=-1)


def test_a_track_drawn_late_is_found_late_by_as_much() -> None:
    frames = np.arange(80.0)
    theirs = _track(frames)
    ours = _track(frames - 1.35) + [12.0, -7.0, 0.0]  # 1.35 frames late, placed elsewhere
    ours[::9, 2] = 0.0  # some joints missing
    delay, residual = detector_delay(ours, theirs, 60.0)
    assert delay == pytest.approx(1.35, abs=0.06)
    assert residual < 0.5
    assert detector_delay(theirs, ours, 60.0)[0] == pytest.approx(-1.35, abs=0.06)


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="one shape"):
        detector_delay(np.zeros((40, 5, 3)), np.zeros((40, 4, 3)), 60.0)
    with pytest.raises(ValueError, match="more than 20 frames"):
        detector_delay(np.zeros((20, 5, 3)), np.zeros((20, 5, 3)), 60.0)
