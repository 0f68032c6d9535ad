"""`flex2anim train`: config files and overrides, the run folder, checkpoints and resume."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from flex2anim.cli import main
from flex2anim.data.clips import clip_split, save_clip_file, synthetic_clip
from flex2anim.errors import InputError
from flex2anim.model import load_model
from flex2anim.training.config import TrainConfig, load_config
from flex2anim.training.trainer import learning_rate_factor, load_training_state

from _train_helpers import TINY_SETTINGS, tiny_clip_file


def _train(data: str, out, *extra: str) -> None:
    args = ["train", "--data", data, "--out", str(out), "--no-progress", "--device", "cpu"]
    for item in TINY_SETTINGS:
        args += ["--set", item]
    main(args + list(extra))


def test_config_file_and_overrides(tmp_path) -> None:
    toml = tmp_path / "run.toml"
    toml.write_text('lr = 3e-4\nviews = [0.5, 0.5]\n[model]\nchannels = 64\n[loss]\nadversarial = 0.5\n')
    config = load_config(toml, ["model.fusion=conv", "batch_size=4", "device=cpu"])
    assert config.lr == 3e-4 and config.views == (0.5, 0.5) and config.batch_size == 4
    assert config.model.channels == 64 and config.model.fusion == "conv" and config.loss.adversarial == 0.5
    assert config.loss.skeleton == 0.1 and config.loss.root_depth == 1.3  # paper defaults kept
    json_file = tmp_path / "run.json"
    json_file.write_text(json.dumps(config.to_dict()))
    assert load_config(json_file) == config
    assert TrainConfig.from_dict(config.to_dict()) == config


@pytest.mark.parametrize("overrides", [["bogus=1"], ["model.bogus=1"], ["loss.bogus=1"], ["device=tpu"],
                                       ["batch_size=0"], ["model.fusion=median"], ["novalue"]])
def test_bad_config_values_raise_input_error(overrides) -> None:
    with pytest.raises((InputError, ValueError)):
        load_config(None, overrides)


def test_bad_config_file_raises_input_error(tmp_path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("lr = = 1")
    with pytest.raises(InputError):
        load_config(bad)
    with pytest.raises(InputError):
        load_config(tmp_path / "missing.toml")


def test_learning_rate_warms_up_then_decays() -> None:
    config = TrainConfig(steps=1000, warmup_steps=100, min_lr_factor=0.1)
    factors = [learning_rate_factor(step, 0.0, config) for step in (0, 50, 99, 100, 550, 1000)]
    assert factors[0] < factors[1] < factors[2] <= 1.0
    assert factors[3] == pytest.approx(1.0) and factors[4] == pytest.approx(0.55)
    assert factors[5] == pytest.approx(0.1)
    assert learning_rate_factor(200, 1.0, config) == pytest.approx(0.1)  # time budget used up


@pytest.fixture(scope="module")
def clip_file(tmp_path_factory) -> str:
    return tiny_clip_file(tmp_path_factory.mktemp("data") / "clips.npz")


@pytest.fixture(scope="module")
def straight_run(tmp_path_factory, clip_file):
    """A 4-step run: 2 epochs of 2 steps."""
    run = tmp_path_factory.mktemp("straight") / "run"
    _train(clip_file, run, "--epochs", "2")
    return run


def test_train_writes_a_run_folder_with_a_loadable_model(straight_run) -> None:
    records = [json.loads(line) for line in (straight_run / "metrics.jsonl").read_text().splitlines()]
    train = [r for r in records if r["split"] == "train"]
    val = [r for r in records if r["split"] == "val"]
    assert [r["step"] for r in train] == [1, 2, 3, 4] and len(val) == 2
    assert all(np.isfinite(r["total"]) and r["adversarial"] > 0 for r in train)
    assert all(r["mpjpe_clean"] > 0 and r["mpjpe_noisy"] > 0 for r in val)
    assert (straight_run / "learning_curve.png").stat().st_size > 1000
    model = load_model(straight_run / "model_best.pt")
    assert model.config.channels == 16
    state = load_training_state(straight_run / "checkpoint.pt")  # weights-only
    assert json.loads(state["counters"])["step"] == 4


@pytest.mark.slow
def test_resume_continues_and_matches_an_uninterrupted_run(tmp_path, clip_file, straight_run) -> None:
    _train(clip_file, tmp_path / "resumed", "--epochs", "1")
    _train(clip_file, tmp_path / "resumed", "--epochs", "2", "--resume")
    straight = load_training_state(straight_run / "checkpoint.pt")
    resumed = load_training_state(tmp_path / "resumed" / "checkpoint.pt")
    assert json.loads(resumed["counters"])["step"] == 4
    for name, tensor in straight["generator"].items():
        assert torch.allclose(tensor, resumed["generator"][name], atol=1e-5), name
    lines = (tmp_path / "resumed" / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(line)["step"] for line in lines if json.loads(line)["split"] == "train"] == [1, 2, 3, 4]


def test_existing_run_needs_resume_and_resume_needs_a_run(tmp_path, clip_file, straight_run) -> None:
    for out, extra in ((straight_run, "--steps=6"), (tmp_path / "none", "--resume")):
        with pytest.raises(SystemExit) as exit_info:
            _train(clip_file, out, extra)
        assert exit_info.value.code == 2  # one-line error, no traceback


def test_too_few_clips_for_a_validation_split_is_a_one_line_error(tmp_path, capsys) -> None:
    rng = np.random.default_rng(1)
    names = [n for n in (f"clip{i}" for i in range(40)) if clip_split(n, 0.05) == "train"][:3]
    save_clip_file([synthetic_clip(rng, frames=40, name=n) for n in names], tmp_path / "three.npz")
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--data", str(tmp_path / "three.npz"), "--out", str(tmp_path / "run"), "--no-progress",
              "--device", "cpu", "--set", "val_fraction=0.05"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "3 clips give 3 training and 0 validation clips" in err[0] and "about 40" in err[0]
    assert not (tmp_path / "run").exists()


def test_sources_hold_out_subjects_and_validate_per_source(tmp_path, clip_file, straight_run) -> None:
    """Two sources (named after their files), one with a subject hold-out pattern; a fine-tuning
    run from a model file validates those weights at step 0 and keeps them as the best so far."""
    from flex2anim.data.clips import load_clip_file
    from flex2anim.training.config import TrainConfig
    from flex2anim.training.datasets import load_sources, split_source, training_dataset

    other = tmp_path / "beta.npz"
    other.write_bytes(open(clip_file, "rb").read())
    sources = load_sources([clip_file, str(other)], progress=False)
    assert list(sources) == ["clips", "beta"]
    config = TrainConfig(val_holdout={"beta": ["^clip[01]$"]}, window=8)
    train, held = split_source("beta", sources["beta"], config)
    assert sorted(c.name for c in held) == ["clip0", "clip1"] and len(train) == len(load_clip_file(clip_file)) - 2
    assert set(training_dataset(sources, config).sources) == {"clips", "beta"}

    run = tmp_path / "tuned"
    _train(clip_file, run, "--data", str(other), "--set", 'val_holdout.beta=["^clip[01]$"]',
           "--init-from", str(straight_run / "model_best.pt"), "--epochs", "1")
    val = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if '"val"' in line]
    assert [r["step"] for r in val] == [0, 2]
    for key in ("mpjpe_clips_noisy", "mpjpe_beta_noisy", "mpjpe_beta_clean", "mpjpe_beta_noisy_1view"):
        assert val[0][key] > 0
    assert val[0]["mpjpe_noisy"] == pytest.approx((val[0]["mpjpe_clips_noisy"] + val[0]["mpjpe_beta_noisy"]) / 2, abs=1e-3)
    from flex2anim.model import model_metadata

    best = model_metadata(run / "model_best.pt")
    assert best["fps"] == 30.0 and best["best_validation"]["mpjpe_noisy"] == min(r["mpjpe_noisy"] for r in val)
    with pytest.raises(SystemExit) as exit_info:  # weights of another architecture: one-line error
        _train(clip_file, tmp_path / "bad", "--set", "model.channels=32", "--init-from", str(straight_run / "model_best.pt"))
    assert exit_info.value.code == 2
