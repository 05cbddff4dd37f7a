"""The 3D plant model fused from the row views, scored against the vine: organs, buds, errors, time.

    python benchmarks/bench_model3d.py --seeds 9600:9610 [--perception oracle|learned] [--sides one|both]

For each generated vine: the trial's row views (``vinebench.render_views``, depth noise on), the masks
(the renderer's or the learned segmenter's), the fusion (``pruning.fusion3d.fuse_views``) and its
score (``vinebench.evaluation.model3d.score_model3d``: an organ matches a spec organ of its type within
10 mm over most of its length, a bud within 10 mm). Prints one line per vine and the pooled figures
(matches over all vines) with a bootstrap 95 % interval over vines, and the fusion's wall time per vine
on this machine (mean and largest).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def pooled(rows: list[dict], part: str, kind: str | None = None) -> tuple[float, float, float, float]:
    """(recall, precision, recall interval low, high) over all vines' matches; interval by resampling vines."""
    def get(r: dict) -> dict:
        return r[part][kind] if kind else r[part]

    def rates(idx) -> tuple[float, float]:
        m = sum(get(rows[i])["matched"] for i in idx)
        s = sum(get(rows[i])["spec"] for i in idx)
        f = sum(get(rows[i])["fused"] for i in idx)
        return (m / s if s else 1.0), (m / f if f else 1.0)

    rec, prec = rates(range(len(rows)))
    rng = np.random.default_rng(0)
    boot = [rates(rng.integers(len(rows), size=len(rows)))[0] for _ in range(2000)]
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return rec, prec, float(lo), float(hi)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="9600:9610")
    ap.add_argument("--perception", choices=("oracle", "learned"), default="oracle")
    ap.add_argument("--sides", choices=("one", "both"), default="one")
    args = ap.parse_args()
    from sim import gl
    from sim.generator import generate
    from pruning.fusion3d import class_map, fuse_views
    from vinebench.api import learned_segmenter, render_views, segment
    from vinebench.errors import UsageError
    from vinebench.evaluation.model3d import score_model3d
    from vinebench.io import parse_seed_range

    try:
        seeds = parse_seed_range(args.seeds)
    except UsageError as exc:
        print(f"bench_model3d: error: {exc}", file=sys.stderr)
        return 2
    gl.ensure_backend()
    learned = learned_segmenter() if args.perception == "learned" else None
    rows, times = [], []
    for seed in tqdm(seeds, file=sys.stderr, desc="vines"):
        vine = generate(seed)
        pairs = segment(render_views(vine, seed, None, sides=args.sides), learned)
        t = time.perf_counter()
        model = fuse_views([(f, class_map(i, f.depth_m.shape)) for f, i in pairs])
        times.append(time.perf_counter() - t)
        cams = [{"K": f.K.tolist(), "world_from_camera": f.world_from_camera.tolist(), "width": f.width,
                 "height": f.height} for f, _ in pairs]
        m = score_model3d(model.to_json(), vine, cams)
        rows.append(m)
        c, n = m["organs"]["cane"], m["nodes"]
        print(f"seed {seed}: {len(pairs)} views, canes {c['matched']}/{c['spec']} found, {c['fused']} fused; "
              f"buds {n['matched']}/{n['spec']} found, {n['fused']} fused; centreline "
              f"{m['median_centreline_error_mm']} mm, radius {m['median_radius_error_mm']} mm; {times[-1]:.2f} s")
    print(f"vines: {len(rows)} (seeds {args.seeds}), {args.perception} masks, sides {args.sides}")
    for kind in ("main_cordon", "arm", "spur", "cane"):
        rec, prec, lo, hi = pooled(rows, "organs", kind)
        print(f"  {kind:11s} recall {rec:.3f} (95 % {lo:.3f}-{hi:.3f}), precision {prec:.3f}")
    rec, prec, lo, hi = pooled(rows, "nodes")
    print(f"  {'buds':11s} recall {rec:.3f} (95 % {lo:.3f}-{hi:.3f}), precision {prec:.3f}")
    cl = [r["median_centreline_error_mm"] for r in rows if r["median_centreline_error_mm"] is not None]
    rr = [r["median_radius_error_mm"] for r in rows if r["median_radius_error_mm"] is not None]
    print(f"  median over vines: centreline error {np.median(cl):.2f} mm, radius error {np.median(rr):.2f} mm")
    print(f"  fusion wall time per vine: mean {np.mean(times):.2f} s, largest {np.max(times):.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
