"""Environment throughput: steps per second of ApproachCut-v0 (state and rgbd observations, random and
scripted actions) and PruneVine-v0 (one cut per step).

Usage: python benchmarks/bench_envs.py [--steps N]
Prints one line per configuration: steps/s over N steps (resets included, construction excluded).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout, not an installed copy

import vinebench.envs  # noqa: F401
from vinebench.approach import ApproachParams


def approach_sps(steps: int, **kwargs) -> tuple[float, int]:
    env = gym.make("vinebench/ApproachCut-v0", **kwargs)
    env.reset(seed=0)
    env.action_space.seed(0)
    episodes = 0
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
            episodes += 1
    dt = time.perf_counter() - t0
    env.close()
    return steps / dt, episodes


def prune_sps(episodes: int) -> tuple[float, int]:
    env = gym.make("vinebench/PruneVine-v0")
    a = ApproachParams().vector(env.unwrapped.param_names).astype(np.float32)
    n = 0
    t0 = time.perf_counter()
    for ep in range(episodes):
        env.reset(seed=ep)
        done = False
        while not done:
            _, _, done, _, _ = env.step(a)
            n += 1
    return n / (time.perf_counter() - t0), n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=1000)
    args = ap.parse_args()
    for label, kw in [("state", {}), ("state, joint actions", {"action_type": "joint"}),
                      ("rgbd 128x96", {"obs_mode": "rgbd"}), ("rgbd 320x240", {"obs_mode": "rgbd", "image_size": (320, 240)})]:
        n = args.steps if "rgbd" not in label else max(100, args.steps // 5)
        sps, eps = approach_sps(n, **kw)
        print(f"ApproachCut-v0 {label:22s}: {sps:8.1f} steps/s ({n} steps, {eps} episodes ended; 20 ms sim per step "
              f"= {sps * 0.02:.1f}x real time)")
    sps, n = prune_sps(2)
    print(f"PruneVine-v0 (default params)      : {sps:8.2f} steps/s ({n} cuts, planning + execution per step)")


if __name__ == "__main__":
    main()
