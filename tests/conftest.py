"""Fixtures shared by the tests: paths into the read-only shared data folder."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import pytest

from flex2anim.evaluation.pose2sim import shared_folder


@pytest.fixture(scope="session")
def shared_data() -> Callable[[str], Path]:
    """``shared_data("mocap/bandai")``: that path under ``<shared folder>/data`` (``$FLEX2ANIM_SHARED``,
    see :func:`flex2anim.evaluation.pose2sim.shared_folder`); the calling test is skipped when it is missing."""

    def lookup(relative: str) -> Path:
        path = shared_folder() / "data" / relative
        if not path.exists():
            pytest.skip(f"shared data not found: {path} (set FLEX2ANIM_SHARED)")
        return path

    return lookup
