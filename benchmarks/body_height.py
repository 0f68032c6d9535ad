"""How well the network's body height follows the true one, against a fixed typical height.

Uncalibrated views cannot measure a body's size (a body twice as large twice as far away gives the same
images), so whatever size the network predicts is a guess; this prints, for each setting (exact or noisy
2D, static or moving cameras) over the benchmark's samples of several seeds, the true and the network's
mean T-pose height, their correlation, and the mean absolute height error of the network's guess and of
``flex2anim.skeleton.TYPICAL_BODY_HEIGHT`` (the middle of the training heights, what the refinement
scales its result to: ``RefineOptions.body_height``) and of the network's mean height over the samples
taken as one fixed guess. ``--as-eval`` draws the samples as ``flex2anim eval`` does (``--clips 8
--seeds 0,1,2``: the page's seeds table). The network alone is run (no refinement), so it
takes a minute or two.

    python benchmarks/body_height.py --data ../shared/data/mocap/bandai --data ../shared/data/mocap/reactidle \\
        --clips 24 --seeds 0,1,2,3
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from flex2anim.data.dataset import clips_with_window
from flex2anim.evaluation import suite
from flex2anim.evaluation.mocap_eval import EvalConfig, load_clips, select_clip_files, setting_samples
from flex2anim.inference import network_answer
from flex2anim.model import load_model
from flex2anim.normalize import DEFAULT_FOCAL
from flex2anim.skeleton import TYPICAL_BODY_HEIGHT


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", action="append", required=True, help="mocap folder (repeatable)")
    parser.add_argument("--clips", type=int, default=24, help="clips chosen per seed (one sample each that is long enough)")
    parser.add_argument("--seeds", default="0,1,2,3")
    parser.add_argument("--views", type=int, default=4)
    parser.add_argument("--as-eval", action="store_true",
                        help="as many samples as clips, drawn in turn from those long enough (as `flex2anim eval` and the page's seeds table draw them)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    model = load_model()
    seeds = [int(s) for s in args.seeds.split(",")]
    clips = {seed: load_clips(select_clip_files(args.data, args.clips, seed)) for seed in seeds}
    for noisy in (False, True):
        for moving in (False, True):
            true, guess = [], []
            for seed in seeds:
                config = EvalConfig(views=(args.views,), seed=seed)
                chosen = clips[seed] if args.as_eval else clips_with_window(clips[seed], config.frames, config.fps)
                for sample in setting_samples(chosen, args.views, noisy, moving, config):
                    joints = np.asarray(sample["keypoints_px"], dtype=np.float64)
                    size = np.asarray(sample["image_size"], dtype=np.float64)
                    answer = network_answer(model, joints, size[:, 0], size[:, 1], DEFAULT_FOCAL, fps=config.fps)
                    guess.append(suite.body_height(answer.bone_lengths))
                    true.append(suite.true_body_height(sample))
            t, g = np.array(true), np.array(guess)
            print(f"{args.views} views, {'noisy' if noisy else 'exact'} 2D, {'moving' if moving else 'static'} cameras, "
                  f"{len(t)} samples: true mean {t.mean():.3f} m, network mean {g.mean():.3f} m, r {np.corrcoef(t, g)[0, 1]:.2f}; "
                  f"mean |error| network {np.abs(g - t).mean():.3f} m, typical {TYPICAL_BODY_HEIGHT:g} m {np.abs(TYPICAL_BODY_HEIGHT - t).mean():.3f} m, "
                  f"the network's mean height {np.abs(g.mean() - t).mean():.3f} m",
                  flush=True)


if __name__ == "__main__":
    main()
