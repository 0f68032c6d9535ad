"""Clip files, the clip cache and the `flex2anim sample` command."""

import os
import shutil
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from flex2anim.cli import main
from flex2anim.data.clips import (
    build_clip_cache, cache_key, load_clip_file, loading_sources, save_clip_file, synthetic_clip,
)
from flex2anim.data.contacts import ContactThresholds

_FILES = ("dataset-1_walk_normal_001.bvh.gz", "dataset-2_raise-up-both-hands_normal_001.bvh.gz")


@pytest.fixture()
def bandai(shared_data: Callable[[str], Path]) -> Path:
    """The shared Bandai folder with the two clips these tests use (skipped without them)."""
    for name in _FILES:
        shared_data(f"mocap/bandai/{name}")
    return shared_data("mocap/bandai")


def test_clip_file_round_trip(tmp_path):
    clips = [synthetic_clip(np.random.default_rng(i), frames=30 + i, name=f"c{i}.bvh") for i in range(3)]
    save_clip_file(clips, tmp_path / "clips.npz")
    loaded = load_clip_file(tmp_path / "clips.npz")
    assert [c.name for c in loaded] == [c.name for c in clips]
    for a, b in zip(clips, loaded):
        np.testing.assert_array_equal(a.rotations, b.rotations)
        np.testing.assert_array_equal(a.root_positions, b.root_positions)
        np.testing.assert_array_equal(a.contacts, b.contacts)
        np.testing.assert_array_equal(a.bone_lengths, b.bone_lengths)
        assert a.fps == b.fps


def test_synthetic_clip_floor_at_zero():
    clip = synthetic_clip(np.random.default_rng(0))
    assert clip.contacts.shape == (clip.num_frames, 2)
    assert np.all(clip.root_positions[:, 1] > 0.5)


def test_cache_is_built_once_and_keyed_by_files(tmp_path, bandai):
    folder = tmp_path / "mocap"
    folder.mkdir()
    for name in _FILES:
        shutil.copy(bandai / name, folder / name)
    clips = build_clip_cache([folder], cache_dir=tmp_path / "cache", workers=1, progress=False)
    assert [c.name for c in clips] == sorted(_FILES)
    cached = list((tmp_path / "cache").glob("clips-*.npz"))
    assert len(cached) == 1
    again = build_clip_cache([folder], cache_dir=tmp_path / "cache", workers=1, progress=False)
    np.testing.assert_array_equal(again[0].rotations, clips[0].rotations)
    assert clips[0].fps == pytest.approx(30.0, abs=1e-3)
    assert abs(np.percentile(clips[1].root_positions[:, 1], 50) - 0.9) < 0.2  # standing: hips ~0.9 m above the floor
    old_key = cache_key(sorted(folder.iterdir()))
    os.utime(folder / _FILES[0], ns=(1, 1))
    assert cache_key(sorted(folder.iterdir())) != old_key


def test_cache_key_covers_the_code_and_the_options(tmp_path, monkeypatch):
    """Every module that shapes a clip is hashed (found from the imports), and the thresholds."""
    repo = Path(__file__).resolve().parents[1]
    sources = {p.relative_to(repo).as_posix() for p in loading_sources()}
    assert {"exporters/bvh.py", "flex2anim/skeleton.py", "flex2anim/rotations.py", "flex2anim/kinematics.py",
            "flex2anim/motion.py", "flex2anim/mocap.py", "flex2anim/data/contacts.py", "flex2anim/data/clips.py"} <= sources
    assert not any(name.startswith(("flex2anim/model/", "flex2anim/training/")) for name in sources)
    clip = tmp_path / "a.bvh"
    clip.write_text("x")
    key = cache_key([clip])
    assert cache_key([clip], ContactThresholds(floor_percentile=10.0)) != key
    kinematics = next(p for p in loading_sources() if p.name == "kinematics.py")
    original = Path.read_bytes

    def edited(path: Path) -> bytes:
        return original(path) + (b"# edited" if path == kinematics else b"")

    monkeypatch.setattr(Path, "read_bytes", edited)
    assert cache_key([clip]) != key


def test_sample_command_writes_png(tmp_path, monkeypatch, bandai):
    monkeypatch.setenv("FLEX2ANIM_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "sample.png"
    main(["sample", "--data", str(bandai / _FILES[0]), "-o", str(out), "--seed", "1", "--views", "3"])
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert out.stat().st_size < 300_000


def test_sample_command_rejects_missing_data(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["sample", "--data", str(tmp_path / "nothing"), "-o", str(tmp_path / "x.png")])
    assert exit_info.value.code == 2
    assert "nothing" in capsys.readouterr().err
