"""``flex2anim eval`` end to end on a tiny configuration (1 shared mocap clip, T = 32, 2 view counts)."""

import json
from pathlib import Path

import pytest
import torch

from flex2anim.cli import main


@pytest.fixture(scope="module")
def mocap(shared_data) -> Path:
    """The shared ReActIdle clips (skipped without them)."""
    return shared_data("mocap/reactidle")


@pytest.fixture(scope="module")
def model_file(tmp_path_factory) -> Path:
    """A small untrained model file (the shipped one may not exist in a checkout)."""
    from flex2anim.model import FlexNet, ModelConfig, save_model

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("model") / "tiny.pt"
    save_model(path, FlexNet(ModelConfig(channels=16, skeleton_channels=8, heads=2, encoder_blocks=1)))
    return path


@pytest.mark.slow
def test_eval_writes_json_and_markdown_tables(tmp_path, model_file, mocap, capsys):
    out = tmp_path / "eval"
    main(["eval", "--data", str(mocap), "--model", str(model_file), "--clips", "1", "--frames", "32",
          "--views", "1,2", "--no-ik", "--device", "cpu", "--out-dir", str(out)])
    report = json.loads((out / "eval.json").read_text())
    rows = report["rows"]
    settings = {(r["noise"], r["moving"]) for r in rows}
    assert settings == {(False, False), (False, True), (True, False), (True, True)}
    methods = {r["method"] for r in rows if r["views"] == 2}
    assert {"FLEX", "FLEX, view 0 only", "FLEX + refinement", "FLEX + refinement, height given", "DLT, exact cameras",
            "DLT, cameras ±3 %", "DLT, cameras ±4 %", "DLT, estimated cameras"} == methods
    assert {r["method"] for r in rows if r["views"] == 1} == {"FLEX"}
    exact = [r for r in rows if r["method"] == "DLT, exact cameras" and not r["noise"]]
    assert all(r["values"]["mpjpe"] < 1.0 for r in exact)  # noise-free DLT with exact cameras: ~0 mm
    assert len(report["metadata"]["clips"]) == 1
    assert all(r["values"]["contact_f1"] is None for r in rows if r["method"].startswith("DLT"))  # NaN -> null
    markdown = (out / "eval.md").read_text()
    assert "| DLT, estimated cameras | 2 |" in markdown and "MPJPE (mm)" in markdown
    assert "wrote" in capsys.readouterr().out


def test_eval_rejects_bad_views(tmp_path, mocap, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["eval", "--data", str(mocap), "--views", "0,x", "--out-dir", str(tmp_path)])
    assert exit_.value.code == 2
    assert "--views" in capsys.readouterr().err
