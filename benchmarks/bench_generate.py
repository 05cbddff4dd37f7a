"""Generation time per vine: ``sim.generator.generate(seed)`` over 50 seeds (plain script, prints figures).

Usage: ``python benchmarks/bench_generate.py [--seeds 0:50]``
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout, not an installed copy

from sim.generator import generate
from vinebench.io import parse_seed_range


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", default="0:50", help="seed range A:B (default 0:50)")
    seeds = parse_seed_range(ap.parse_args().seeds)
    generate(seeds[0])  # warm-up: imports and first-call costs
    times, canes, segments, nodes, sizes = [], [], [], [], []
    for s in seeds:
        t0 = time.perf_counter()
        v = generate(s)
        times.append(time.perf_counter() - t0)
        cs = [o for o in v.organs if o.type == "cane"]
        canes.append(len(cs))
        segments.append(sum(math.ceil(o.length / 0.05 - 1e-9) for o in cs))
        nodes.append(sum(len(o.nodes) for o in cs))
        sizes.append(len(v.to_json()))
    ms = [1000 * t for t in times]
    print(f"seeds {seeds.start}:{seeds.stop} ({len(seeds)} vines)")
    print(f"generate: mean {statistics.mean(ms):.2f} ms, median {statistics.median(ms):.2f} ms, max {max(ms):.2f} ms per vine")
    print(f"canes per vine: mean {statistics.mean(canes):.1f} (min {min(canes)}, max {max(canes)})")
    print(f"cane segments at 5 cm: mean {statistics.mean(segments):.0f} (max {max(segments)})")
    print(f"nodes per vine: mean {statistics.mean(nodes):.0f}")
    print(f"spec JSON: mean {statistics.mean(sizes) / 1024:.1f} KiB")


if __name__ == "__main__":
    main()
