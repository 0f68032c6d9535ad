"""Frame rate from an MP4/MOV header: hand-built boxes (both ``mdhd`` versions, ``moov`` after
``mdat`` or before it, 64-bit sizes) and the Pose2Sim demo's real videos."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest

from flex2anim.keypoints.video_rate import video_frame_rate



def _box(kind: bytes, payload: bytes, large: bool = False) -> bytes:
    if large:
        return struct.pack(">I4sQ", 1, kind, 16 + len(payload)) + payload
    return struct.pack(">I4s", 8 + len(payload), kind) + payload


def _trak(handler: bytes, timescale: int, runs: list[tuple[int, int]], version: int = 0) -> bytes:
    hdlr = _box(b"hdlr", bytes(8) + handler + bytes(12) + b"\0")
    if version == 0:
        mdhd = _box(b"mdhd", bytes([0, 0, 0, 0]) + struct.pack(">IIII", 0, 0, timescale, 0) + bytes(4))
    else:
        mdhd = _box(b"mdhd", bytes([1, 0, 0, 0]) + struct.pack(">QQIQ", 0, 0, timescale, 0) + bytes(4))
    stts = _box(b"stts", bytes(4) + struct.pack(">I", len(runs)) + b"".join(struct.pack(">II", c, d) for c, d in runs))
    stbl = _box(b"stbl", stts)
    return _box(b"trak", _box(b"mdia", mdhd + hdlr + _box(b"minf", stbl)))


@pytest.mark.parametrize("moov_first", [True, False])
def test_rate_of_the_video_track(tmp_path: Path, moov_first: bool) -> None:
    audio = _trak(b"soun", 48000, [(100, 1024)])
    video = _trak(b"vide", 12800, [(240, 512), (1, 256)], version=1)  # 25 fps, one short last frame
    moov = _box(b"moov", audio + video)
    mdat = _box(b"mdat", bytes(1000), large=True)
    body = _box(b"ftyp", b"isom" + bytes(4)) + (moov + mdat if moov_first else mdat + moov)
    (tmp_path / "clip.mp4").write_bytes(body)
    assert video_frame_rate(tmp_path / "clip.mp4") == pytest.approx(241 * 12800 / (240 * 512 + 256))


def test_not_a_video_gives_none(tmp_path: Path) -> None:
    (tmp_path / "text.mp4").write_text("not a video at all")
    assert video_frame_rate(tmp_path / "text.mp4") is None
    (tmp_path / "cut.mp4").write_bytes(_box(b"ftyp", b"isom") + struct.pack(">I4s", 500, b"moov") + bytes(10))
    assert video_frame_rate(tmp_path / "cut.mp4") is None
    assert video_frame_rate(tmp_path / "missing.mp4") is None


def test_pose2sim_demo_videos_are_60_fps(shared_data) -> None:
    videos = sorted(shared_data("pose2sim_demo").rglob("*.mp4"))
    assert videos and {video_frame_rate(path) for path in videos} == {60.0}
