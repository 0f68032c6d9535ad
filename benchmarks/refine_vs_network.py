"""Whether the refinement beats the network alone, sample by sample and seed by seed: the "FLEX" and
"FLEX + refinement" rows of `flex2anim eval` (held-out mocap clips, the benchmark's seeded samples, as many
as clips, drawn in turn from those long enough) for several seeds, with how many samples the refinement made worse than the network's own
answer (by more than 1 mm MPJPE; the issue asks that it never do). The page's accuracy tables use one
seed; this shows how far their comparison of the two holds on others.

    python benchmarks/refine_vs_network.py --data ../shared/data/mocap/bandai --data ../shared/data/mocap/reactidle \\
        --clips 8 --views 2,4 --seeds 0,1,2
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor
from functools import partial
from itertools import product

import numpy as np
import torch

from flex2anim.evaluation import suite
from flex2anim.evaluation.mocap_eval import EvalConfig, load_clips, select_clip_files, setting_samples
from flex2anim.model import load_model

SETTINGS = tuple(product((False, True), (False, True)))  # (noisy, moving)


def compare(data: list[str], clips: int, views: int, noisy: bool, moving: bool, seed: int) -> tuple[list[float], list[float]]:
    """``(network, refined)`` MPJPE (mm) of every sample of one setting and seed, as `flex2anim eval` scores them."""
    torch.set_num_threads(1)
    samples = setting_samples(load_clips(select_clip_files(data, clips, seed)), views, noisy, moving,
                              EvalConfig(views=(views,), seed=seed))
    model = load_model()
    network, refined = ([method(sample, np.random.default_rng([seed, i])) for i, sample in enumerate(samples)]
                        for method in (suite.flex_method(model), suite.flex_refined_method(model)))
    return suite.sample_mpjpe(network, samples), suite.sample_mpjpe(refined, samples)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", action="append", required=True, help="mocap folder (repeatable)")
    parser.add_argument("--clips", type=int, default=8)
    parser.add_argument("--views", default="2,4", help="comma-separated view counts")
    parser.add_argument("--seeds", default="0,1,2", help="comma-separated seeds")
    parser.add_argument("--workers", type=int, default=2, help="processes (one torch thread each)")
    args = parser.parse_args()
    views = [int(v) for v in args.views.split(",")]
    seeds = [int(s) for s in args.seeds.split(",")]
    jobs = [(k, noisy, moving, seed) for k in views for noisy, moving in SETTINGS for seed in seeds]
    start = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        results = list(pool.map(partial(compare, args.data, args.clips), *zip(*jobs)))
    print(f"{args.clips} samples per seed, drawn in turn from {args.clips} clips (those long enough); MPJPE (mm) of the "
          "network alone and refined; samples made worse "
          f"than the network by more than {suite.WORSE_MM:g} mm ({time.perf_counter() - start:.0f} s)\n")
    print("| K | setting | seed | network | refined | samples made worse |")
    print("|---:|:---|---:|---:|---:|---:|")
    by_setting: dict[tuple[int, bool, bool], list[tuple[list[float], list[float]]]] = {}
    for (k, noisy, moving, seed), (network, refined) in zip(jobs, results):
        by_setting.setdefault((k, noisy, moving), []).append((network, refined))
        print(f"| {k} | {'noisy' if noisy else 'exact'} 2D, {'moving' if moving else 'static'} | {seed} | "
              f"{np.mean(network):.1f} | {np.mean(refined):.1f} | {suite.made_worse(network, refined)} of {len(network)} |")
    print("\nMean over the seeds:\n")
    print("| K | setting | network | refined | samples made worse |")
    print("|---:|:---|---:|---:|---:|")
    for (k, noisy, moving), pairs in by_setting.items():
        network = [v for pair in pairs for v in pair[0]]
        refined = [v for pair in pairs for v in pair[1]]
        print(f"| {k} | {'noisy' if noisy else 'exact'} 2D, {'moving' if moving else 'static'} | {np.mean(network):.1f} | "
              f"{np.mean(refined):.1f} | {suite.made_worse(network, refined)} of {len(network)} |")


if __name__ == "__main__":
    main()
