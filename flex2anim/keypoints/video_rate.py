"""The frame rate of an MP4 / MOV video from its container header, without decoding it.

ISO base media files (``.mp4``, ``.m4v``, ``.mov``) are a tree of boxes (4-byte big-endian size,
4-byte type; size 1: a 64-bit size follows; size 0: to the end of the file). The video track
is the ``moov/trak`` whose ``mdia/hdlr`` handler is ``vide``; its ``mdia/mdhd`` gives the time
scale (ticks per second) and ``mdia/minf/stbl/stts`` the duration of every sample (frame) in
ticks. The rate is ``frames * timescale / total ticks``.
"""

from __future__ import annotations

import struct
from pathlib import Path

#: File suffixes read by :func:`video_frame_rate`.
SUFFIXES = (".mp4", ".m4v", ".mov")
#: Largest ``moov`` box read into memory (its sample tables), in bytes.
MAX_MOOV = 64 * 2**20
_CONTAINERS = (b"trak", b"mdia", b"minf", b"stbl")


def video_frame_rate(path: Path) -> float | None:
    """Frames per second of the first video track of ``path``; None when it cannot be read."""
    try:
        with path.open("rb") as handle:
            moov = _find_top_level(handle, b"moov")
    except OSError:
        return None
    if moov is None:
        return None
    for trak in _boxes(moov, b"trak"):
        rate = _track_rate(trak)
        if rate is not None:
            return rate
    return None


def _find_top_level(handle, kind: bytes) -> bytes | None:
    """The payload of the first top-level box of type ``kind``, seeking over the others."""
    while True:
        start = handle.tell()
        header = handle.read(8)
        if len(header) < 8:
            return None
        size, box = struct.unpack(">I4s", header)
        offset = 8
        if size == 1:
            large = handle.read(8)
            if len(large) < 8:
                return None
            size, offset = struct.unpack(">Q", large)[0], 16
        if box == kind:
            length = (size - offset) if size else MAX_MOOV
            return handle.read(min(length, MAX_MOOV)) if length >= 0 else None
        if size < offset:
            return None
        handle.seek(start + size)


def _boxes(data: bytes, kind: bytes) -> list[bytes]:
    """Payloads of the boxes of type ``kind`` directly inside ``data``."""
    out, position = [], 0
    while position + 8 <= len(data):
        size, box = struct.unpack_from(">I4s", data, position)
        offset = 8
        if size == 1 and position + 16 <= len(data):
            size, offset = struct.unpack_from(">Q", data, position + 8)[0], 16
        elif size == 0:
            size = len(data) - position
        if size < offset:
            break
        if box == kind:
            out.append(data[position + offset: position + size])
        position += size
    return out


def _child(data: bytes, *path: bytes) -> bytes | None:
    for kind in path:
        found = _boxes(data, kind)
        if not found:
            return None
        data = found[0]
    return data


def _track_rate(trak: bytes) -> float | None:
    hdlr, mdhd = _child(trak, b"mdia", b"hdlr"), _child(trak, b"mdia", b"mdhd")
    stts = _child(trak, b"mdia", b"minf", b"stbl", b"stts")
    if hdlr is None or mdhd is None or stts is None or len(hdlr) < 12 or hdlr[8:12] != b"vide" or len(stts) < 8:
        return None
    if mdhd[0] == 1 and len(mdhd) >= 24:
        timescale = struct.unpack_from(">I", mdhd, 20)[0]
    elif len(mdhd) >= 16:
        timescale = struct.unpack_from(">I", mdhd, 12)[0]
    else:
        return None
    entries = struct.unpack_from(">I", stts, 4)[0]
    if len(stts) < 8 + 8 * entries:
        return None
    frames = ticks = 0
    for i in range(entries):
        count, delta = struct.unpack_from(">II", stts, 8 + 8 * i)
        frames, ticks = frames + count, ticks + count * delta
    if not (frames and ticks and timescale):
        return None
    return frames * timescale / ticks
