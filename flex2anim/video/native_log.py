"""Native libraries' log chatter kept off the terminal.

MediaPipe's C++ graph and TensorFlow Lite write start-up notes straight to the process's stderr
(file descriptor 2), a dozen lines per video ("Feedback manager requires a model with a single
signature inference...", "Created TensorFlow Lite XNNPACK delegate for CPU"), and no environment
variable silences them (``GLOG_minloglevel``, ``TF_CPP_MIN_LOG_LEVEL`` do not reach absl logging).
:func:`native_stderr_filtered` sends file descriptor 2 to a temporary file while a detector runs,
keeps Python's own ``sys.stderr`` (progress bars, messages) on the terminal, and afterwards passes
on every captured line except those notes: informational and warning lines of absl/glog and
TensorFlow Lite. Errors and anything unrecognised still reach the user.
"""

from __future__ import annotations

import os
import re
import sys
import tempfile
from contextlib import contextmanager
from typing import Iterator

#: Captured lines dropped: absl/glog ``I``/``W`` lines (``W0000 00:00:1797743871.63 19068 file.cc:114] ...``,
#: ``W20231107 20:04:23.74 377746 file.cc:168] ...``), TensorFlow Lite's ``INFO:`` lines and the
#: loggers' "before initialisation" notices.
BENIGN = re.compile(
    r"^(?:[IW]\d{4,8} \d\d:\d\d:\d+\.\d+\s+\d+ \S+:\d+\] .*"
    r"|INFO: .*"
    r"|WARNING: All log messages before absl::InitializeLog\(\) is called are written to STDERR"
    r"|WARNING: Logging before InitGoogleLogging\(\) is written to STDERR)$"
)


def passed_on(captured: str) -> str:
    """The lines of ``captured`` native stderr output that are not :data:`BENIGN`, newline-terminated."""
    kept = [line for line in captured.splitlines() if line.strip() and not BENIGN.match(line)]
    return "".join(f"{line}\n" for line in kept)


@contextmanager
def native_stderr_filtered() -> Iterator[None]:
    """Inside: file descriptor 2 goes to a temporary file and ``sys.stderr`` to a duplicate of the
    original stderr. On leaving (also on an exception): both restored, and the captured lines that
    are not :data:`BENIGN` written to stderr. Process-wide: enter it from one thread, around the
    threads that run native code."""
    sys.stderr.flush()
    original = sys.stderr
    saved = os.dup(2)
    with tempfile.TemporaryFile() as capture:
        terminal = open(os.dup(saved), "w", buffering=1, encoding=getattr(original, "encoding", None) or "utf-8",
                        errors="backslashreplace")
        os.dup2(capture.fileno(), 2)
        sys.stderr = terminal
        try:
            yield
        finally:
            terminal.flush()
            sys.stderr = original
            os.dup2(saved, 2)
            os.close(saved)
            terminal.close()
            capture.seek(0)
            kept = passed_on(capture.read().decode("utf-8", errors="backslashreplace"))
            if kept:
                original.write(kept)
                original.flush()
