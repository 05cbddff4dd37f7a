"""Render time per RGB-D view (GL passes, ground truth and depth noise) on this machine.

    python benchmarks/bench_render.py [--seeds 0:3] [--views 10] [--width 640 --height 480]

Prints, per generated vine: scene build + compile time, renderer (GL context)
creation, and per view the GL passes alone (colour + depth, segmentation) and the full view
(passes + instance image + COCO RLE + depth noise), median over the views
after one warm-up view. Reuses one renderer across the views of a vine.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout, not an installed copy

from sim import gl

gl.ensure_backend()

import mujoco  # noqa: E402

from sim.camera import camera_for_vine  # noqa: E402
from sim.generator import generate  # noqa: E402
from sim.render import SceneRenderer  # noqa: E402
from sim.scene import build_scene  # noqa: E402
from vinebench.io import parse_seed_range  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="0:3")
    ap.add_argument("--views", type=int, default=10)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    args = ap.parse_args()
    print(f"backend {gl.ensure_backend()}, {args.width}x{args.height}, {args.views} views per vine")
    all_full, all_raw = [], []
    for seed in parse_seed_range(args.seeds):
        vine = generate(seed)
        t0 = time.perf_counter()
        scene = build_scene(vine, np.random.default_rng(seed))
        t_build = time.perf_counter() - t0
        data = mujoco.MjData(scene.model)
        mujoco.mj_forward(scene.model, data)
        t0 = time.perf_counter()
        renderer = SceneRenderer(scene.model, args.width, args.height)
        t_ctx = time.perf_counter() - t0
        rng = np.random.default_rng(seed)
        raw, full = [], []
        with renderer:
            for k in range(args.views + 1):
                cam = camera_for_vine(vine, rng, args.width, args.height)
                t0 = time.perf_counter()
                renderer.render_raw(data, cam)
                t1 = time.perf_counter()
                renderer.render(data, cam, vine, rng, noise=True, randomize_lighting=True)
                t2 = time.perf_counter()
                if k:  # the first view warms caches and the GL pipeline
                    raw.append(t1 - t0)
                    full.append(t2 - t1)
        all_raw += raw
        all_full += full
        print(f"seed {seed}: {scene.model.ngeom} geoms, build+compile {t_build * 1e3:.0f} ms, "
              f"renderer {t_ctx * 1e3:.0f} ms, GL passes {statistics.median(raw) * 1e3:.1f} ms, "
              f"full view {statistics.median(full) * 1e3:.1f} ms (median)")
    print(f"all: GL passes median {statistics.median(all_raw) * 1e3:.1f} ms, "
          f"full view median {statistics.median(all_full) * 1e3:.1f} ms, "
          f"max {max(all_full) * 1e3:.1f} ms over {len(all_full)} views")


if __name__ == "__main__":
    main()
