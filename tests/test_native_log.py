"""Native libraries' stderr chatter filtered while a detector runs (flex2anim.video.native_log)."""

from __future__ import annotations

import os
import sys

import pytest

from flex2anim.video.native_log import native_stderr_filtered, passed_on

CHATTER = (
    "WARNING: All log messages before absl::InitializeLog() is called are written to STDERR\n"
    "W0000 00:00:1797743871.638944   19068 inference_feedback_manager.cc:114] Feedback manager requires a model "
    "with a single signature inference. Disabling support for feedback tensors.\n"
    "INFO: Created TensorFlow Lite XNNPACK delegate for CPU.\n"
    "W20231107 20:04:23.744423 377746 face_landmarker_graph.cc:168] Face blendshape model contains CPU only ops.\n"
)
ERROR = "E0000 00:00:1797743871.7   19068 calculator_graph.cc:887] INTERNAL: the graph failed\n"


def test_notes_are_dropped_and_errors_kept() -> None:
    assert passed_on(CHATTER) == ""
    assert passed_on(CHATTER + ERROR + "a line nobody expected\n") == ERROR + "a line nobody expected\n"


def test_native_stderr_is_filtered_and_python_stderr_kept(capfd) -> None:
    with native_stderr_filtered():
        os.write(2, (CHATTER + ERROR).encode())
        print("progress 3/10", file=sys.stderr)
    err = capfd.readouterr().err
    assert "progress 3/10" in err and ERROR in err
    assert "inference_feedback_manager" not in err and "XNNPACK" not in err


def test_stderr_is_restored_after_an_exception(capfd) -> None:
    before = sys.stderr
    with pytest.raises(RuntimeError):
        with native_stderr_filtered():
            os.write(2, ERROR.encode())
            raise RuntimeError("detector failed")
    assert sys.stderr is before
    os.write(2, b"after\n")
    err = capfd.readouterr().err
    assert ERROR in err and err.endswith("after\n")
