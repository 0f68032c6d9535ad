"""BVH reader and writer: parsing, semantics, errors, shared clips, round trips."""

from __future__ import annotations

import gzip
import time
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from _synthetic_motion import synthetic_motion
from exporters.bvh import UNIT_SCALES, BvhData, read_bvh, unwrap_euler, write_bvh
from flex2anim.errors import InputError
from flex2anim.motion import Motion
from flex2anim.rotations import euler_to_matrix, matrix_to_euler
from flex2anim.skeleton import NUM_JOINTS

FIXTURES = Path(__file__).parent / "fixtures" / "bvh"


@pytest.fixture(scope="module")
def shared_clips(shared_data: Callable[[str], Path]) -> list[Path]:
    """Every shared mocap clip (the test is skipped without the shared data)."""
    return sorted(shared_data("mocap").glob("*/*.bvh.gz"))


@pytest.fixture(scope="module")
def cmu_daz_clips(shared_data: Callable[[str], Path]) -> list[Path]:
    """Every shared cmu_daz clip (the test is skipped without them)."""
    return sorted(shared_data("cmu_daz").rglob("*.bvh.gz"))


def sample_clips(clips: list[Path]) -> list[Path]:
    """About 10 shared clips: every 150th Bandai clip and 3 ReActIdle clips."""
    bandai = [c for c in clips if c.parent.name == "bandai"][::150]
    reactidle = [c for c in clips if c.parent.name == "reactidle"][:3]
    return bandai + reactidle


# ------------------------------------------------------------------------------------- reading


def test_reads_hierarchy_channels_units_and_fk() -> None:
    bvh = read_bvh(FIXTURES / "chain_cm.bvh")  # CRLF line endings and tabs
    assert bvh.joint_names == ("Hips", "Spine", "LeftUpLeg", "LeftLeg")
    assert bvh.parents == (-1, 0, 0, 2)
    assert bvh.units == "cm" and bvh.scale == 0.01
    np.testing.assert_allclose(bvh.offsets[3], [0.0, -0.4, 0.0])
    assert bvh.channels[2] == ("Xrotation", "Yrotation", "Zrotation")
    assert [bvh.rotation_order(j) for j in range(4)] == ["ZXY", "ZXY", "XYZ", "YZX"]
    assert [(e.name, e.parent) for e in bvh.end_sites] == [("Spine_End", 1), ("LeftLeg_End", 3)]
    assert bvh.frames.shape == (3, 15)
    assert bvh.fps == pytest.approx(30.0, rel=1e-5)

    points = bvh.global_positions(end_sites=True)  # joints, then Spine_End, LeftLeg_End
    # Frame 1: root at (10, 90, -5) cm turned 90 degrees about Z.
    np.testing.assert_allclose(points[1, 0], [0.1, 0.9, -0.05], atol=1e-12)
    np.testing.assert_allclose(points[1, 1], [0.0, 0.9, -0.05], atol=1e-12)
    np.testing.assert_allclose(points[1, 4], [-0.2, 0.9, -0.05], atol=1e-12)
    np.testing.assert_allclose(points[1, 2], [0.1, 1.0, -0.05], atol=1e-12)
    # Frame 2: the thigh turned 90 degrees about X swings the knee forward... to -Z.
    np.testing.assert_allclose(points[2, 3], [0.1, 0.9, -0.4], atol=1e-12)
    np.testing.assert_allclose(points[2, 5], [0.1, 0.9, -0.8], atol=1e-12)


def test_gzip_and_line_endings_read_the_same(tmp_path: Path) -> None:
    text = (FIXTURES / "chain_cm.bvh").read_bytes()
    unix = tmp_path / "unix.bvh"
    unix.write_bytes(text.replace(b"\r\n", b"\n"))
    packed = tmp_path / "packed.bvh.gz"
    packed.write_bytes(gzip.compress(text))
    reference = read_bvh(FIXTURES / "chain_cm.bvh")
    for path in (unix, packed):
        other = read_bvh(path)
        assert other.joint_names == reference.joint_names
        np.testing.assert_array_equal(other.frames, reference.frames)
        np.testing.assert_array_equal(other.offsets, reference.offsets)


def test_position_channels_root_adds_offset_joint_replaces_it() -> None:
    bvh = read_bvh(FIXTURES / "position_channels.bvh")  # repeated MOTION line, trailing blank line
    assert bvh.units == "m"
    translations = bvh.local_translations()
    np.testing.assert_allclose(translations[:, 0], [[0.5, 0.9, 0.0], [0.5, 1.0, 0.0]])  # OFFSET + channels
    np.testing.assert_allclose(translations[:, 1], [[0.0, 0.2, 0.0], [0.0, 0.25, 0.05]])  # channels only
    np.testing.assert_allclose(translations[:, 2], [[0.1, 0.0, 0.0]] * 2)  # OFFSET
    points = bvh.global_positions(end_sites=True)
    np.testing.assert_allclose(points[1, 1], [0.5, 1.25, 0.05])
    np.testing.assert_allclose(points[1, 3], [0.5, 1.55, 0.05])


def test_absolute_root_channels_replace_a_matching_root_offset(tmp_path: Path) -> None:
    text = (FIXTURES / "position_channels.bvh").read_text()
    path = tmp_path / "absolute.bvh"
    path.write_text(text.replace("0.5 0.0 0.0 0 0 0", "0.0 0.9 0.0 0 0 0").replace("0.5 0.1 0.0 0 0 0", "0.1 1.0 0.0 0 0 0"))
    bvh = read_bvh(path)
    assert not bvh.root_offset_added
    np.testing.assert_allclose(bvh.local_translations()[:, 0], [[0.0, 0.9, 0.0], [0.1, 1.0, 0.0]])
    assert read_bvh(FIXTURES / "position_channels.bvh").root_offset_added


def test_joint_names_may_contain_spaces(tmp_path: Path) -> None:
    path = tmp_path / "spaces.bvh"
    path.write_text((FIXTURES / "chain_cm.bvh").read_text().replace("JOINT LeftUpLeg", "JOINT Bip01 L Thigh"))
    assert read_bvh(path).joint_names[2] == "Bip01 L Thigh"


def test_unit_override_and_cmu_scale() -> None:
    assert UNIT_SCALES["cmu"] == pytest.approx(0.056444, abs=1e-6)
    metres = read_bvh(FIXTURES / "chain_cm.bvh", units="m")
    np.testing.assert_allclose(metres.offsets[3], [0.0, -40.0, 0.0])
    inches = read_bvh(FIXTURES / "chain_cm.bvh", units="inch")
    np.testing.assert_allclose(inches.global_positions()[0, 0], [0.0, 90 * 0.0254, 0.0])
    with pytest.raises(ValueError, match="units"):
        read_bvh(FIXTURES / "chain_cm.bvh", units="furlong")


def _broken(tmp_path: Path, old: str, new: str, count: int = 1) -> Path:
    text = (FIXTURES / "chain_cm.bvh").read_text().replace("\r\n", "\n")
    assert old in text
    path = tmp_path / "broken.bvh"
    path.write_text(text.replace(old, new, count))
    return path


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("\t\tEnd Site\n\t\t{\n\t\t\tOFFSET 0 20 0\n\t\t}\n\t}\n", "\t\tEnd Site\n\t\t{\n\t\t\tOFFSET 0 20 0\n\t\t}\n",
         r"line 28: unexpected end of HIERARCHY, expected '\}' closing joint 'Hips'"),
        ("JOINT LeftLeg", "JIONT LeftLeg", r"line 19: expected 'JOINT', 'End Site' or '\}' in joint 'LeftUpLeg'"),
        ("}\nMOTION", "MOTION", "unexpected end of HIERARCHY"),
        ("OFFSET 0 10 0", "OFFSET 0 ten 0", r"line 8: expected a number for OFFSET y"),
        ("10 90 -5 90 0 0", "10 90 -5 90 0", r"line 34: 14 values, expected 15 channels"),
        ("0 90 0 0 0 0 0 0 0 90", "0 90 0 0 0 0 0 0 0 x9", r"line 35: not a number: 'x9'"),
        ("Frames: 3", "Frames: 4", r"'Frames: 4' but the file has 3 frames"),
        ("Frames: 3", "Frames: many", r"expected 'Frames: <count>'"),
        ("Frame Time: 0.0333333", "Frame Time: 0", "Frame Time"),
        ("CHANNELS 3 Zrotation", "CHANNELS 3 Wrotation", "unknown channel 'Wrotation'"),
        ("MOTION", "MOTIONS", "no MOTION section"),
    ],
)
def test_malformed_files_raise_input_errors_naming_file_and_line(tmp_path: Path, old: str, new: str,
                                                                 message: str) -> None:
    path = _broken(tmp_path, old, new)
    with pytest.raises(InputError, match=message) as info:
        read_bvh(path)
    assert info.value.path == str(path)


def test_truncated_and_empty_motion(tmp_path: Path) -> None:
    text = (FIXTURES / "chain_cm.bvh").read_text().replace("\r\n", "\n")
    truncated = tmp_path / "truncated.bvh"
    truncated.write_text(text[: text.rindex("0 0 0 0") - 1])
    with pytest.raises(InputError, match=r"line 35: 11 values, expected 15"):
        read_bvh(truncated)
    empty = tmp_path / "empty.bvh"
    empty.write_text(text[: text.index("Frames:")] + "Frames: 0\nFrame Time: 0.04\n")
    with pytest.raises(InputError, match="no frames"):
        read_bvh(empty)
    with pytest.raises(InputError, match="cannot read"):
        read_bvh(tmp_path / "missing.bvh")


def test_sample_of_shared_clips_loads_fast(shared_clips: list[Path]) -> None:
    clips = sample_clips(shared_clips)
    assert {c.parent.name for c in clips} == {"bandai", "reactidle"}
    for clip in clips:
        start = time.perf_counter()
        bvh = read_bvh(clip)
        seconds = time.perf_counter() - start
        expected_units, expected_fps = ("cm", 30.0) if clip.parent.name == "bandai" else ("m", 24.0)
        assert bvh.units == expected_units, clip
        assert bvh.fps == pytest.approx(expected_fps, rel=1e-3)
        assert bvh.num_frames > 0 and np.all(np.isfinite(bvh.global_positions()))
        if clip.parent.name == "bandai":
            assert seconds < 0.2, (clip, seconds)


@pytest.mark.slow
def test_every_shared_clip_loads(shared_clips: list[Path]) -> None:
    clips = shared_clips
    assert len(clips) >= 1175
    for clip in clips:
        bvh = read_bvh(clip)
        assert bvh.units == ("cm" if clip.parent.name == "bandai" else "m"), clip


def _check_cmu_daz(bvh: BvhData) -> None:
    """cgspeed's Daz skeleton: 43 joints, centimetres (detected), 120 fps headers."""
    assert bvh.units == "cm", bvh.path
    assert bvh.num_joints == 43 and bvh.joint_names[:3] == ("hip", "abdomen", "chest"), bvh.path
    assert bvh.fps == pytest.approx(120.0, rel=1e-4)
    assert np.all(np.isfinite(bvh.global_positions()))


def test_sample_of_cmu_daz_clips_reads_in_centimetres(cmu_daz_clips: list[Path]) -> None:
    clips = cmu_daz_clips[::20]
    assert {c.parent.name for c in clips} >= {"cmu_daz", "salsa"}
    for clip in clips:
        _check_cmu_daz(read_bvh(clip))


@pytest.mark.slow
def test_every_cmu_daz_clip_reads_in_centimetres(cmu_daz_clips: list[Path]) -> None:
    clips = cmu_daz_clips
    assert len(clips) >= 124
    for clip in clips:
        _check_cmu_daz(read_bvh(clip))


# ------------------------------------------------------------------------------------- writing


def _spinning_motion(frames: int = 90) -> Motion:
    """Every joint swings widely (up to 3 rad) while the root spins 2.5 turns about Y, barely tilting."""
    amplitude = np.full(NUM_JOINTS, 3.0)
    amplitude[0] = 0.02
    root = np.stack([np.sin(3 * np.linspace(0, 1, frames)), np.full(frames, 0.9), np.cos(2 * np.linspace(0, 1, frames))], -1)
    return synthetic_motion(frames, views=0, amplitude=amplitude, frequency=2 * np.pi / 90, spin_turns=2.5, root=root, fps=29.97)


@pytest.mark.parametrize("units", ["m", "cm"])
@pytest.mark.parametrize("order", ["ZXY", "XYZ", "YXZ", "ZYX"])
def test_round_trip_reproduces_world_points(tmp_path: Path, units: str, order: str) -> None:
    motion = _spinning_motion()
    path = tmp_path / "clip.bvh"
    write_bvh(motion, path, units=units, euler_order=order)
    bvh = read_bvh(path, units=units)
    assert bvh.joint_names == motion.skeleton.joint_names
    assert bvh.fps == pytest.approx(motion.fps, rel=1e-8)
    points = bvh.global_positions(end_sites=True)
    assert np.abs(points - motion.world_points()).max() < 1e-4
    # Unit detection agrees with the unit written.
    assert read_bvh(path).units == units


def test_written_layout(tmp_path: Path) -> None:
    motion = _spinning_motion(frames=5)
    path = tmp_path / "clip.bvh"
    write_bvh(motion, path, units="cm")
    lines = path.read_text().splitlines()
    assert lines[:5] == ["HIERARCHY", "ROOT Hips", "{", "\tOFFSET 0.000000 0.000000 0.000000",
                         "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"]
    assert all(line.strip() in ("{", "}") for line in lines if "{" in line or "}" in line)
    assert sum(line.strip() == "CHANNELS 3 Zrotation Xrotation Yrotation" for line in lines) == 20
    assert sum(line.strip() == "End Site" for line in lines) == 5
    frame_time = next(line for line in lines if line.startswith("Frame Time:"))
    assert len(frame_time.split(".")[1]) >= 8
    assert lines[lines.index("MOTION") + 1] == "Frames: 5"


def test_euler_angles_are_unwrapped(tmp_path: Path) -> None:
    motion = _spinning_motion()
    path = tmp_path / "clip.bvh"
    write_bvh(motion, path)
    bvh = read_bvh(path)
    steps = np.abs(np.diff(bvh.frames[:, 3:], axis=0))
    assert steps.max() < 90.0  # degrees between frames: no 360 (or 180) jumps
    spin = bvh.frames[:, 3 + "ZXY".index("Y")]
    assert spin[-1] - spin[0] == pytest.approx(900.0, abs=1.0)  # 2.5 turns accumulate


def test_unwrap_euler_keeps_rotations() -> None:
    rng = np.random.default_rng(1)
    angles = np.cumsum(rng.normal(0.0, 0.4, (200, 4, 3)), axis=0)
    wrapped = matrix_to_euler(euler_to_matrix(angles, "ZXY"), "ZXY")
    unwrapped = unwrap_euler(wrapped, "ZXY")
    np.testing.assert_allclose(euler_to_matrix(unwrapped, "ZXY"), euler_to_matrix(angles, "ZXY"), atol=1e-9)
    assert np.abs(np.diff(unwrapped, axis=0)).max() < np.pi / 2


def test_writer_rejects_bad_arguments_and_writes_nothing(tmp_path: Path) -> None:
    motion = _spinning_motion(frames=3)
    path = tmp_path / "clip.bvh"
    with pytest.raises(ValueError, match="units"):
        write_bvh(motion, path, units="inch")
    with pytest.raises(ValueError, match="euler_order"):
        write_bvh(motion, path, euler_order="XXY")
    assert not path.exists() and not list(tmp_path.iterdir())
