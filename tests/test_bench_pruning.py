"""benchmarks/bench_pruning.py: estimated cuts that a trial would score as damaging."""

import importlib.util
from pathlib import Path

from pruning.cut_request import CutRequest
from sim.spec import load_spec
from vinebench.evaluation.ground_truth import gt_cuts

_ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("bench_pruning", _ROOT / "benchmarks" / "bench_pruning.py")
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)


def test_damaging_estimates_flag_cuts_on_the_cordon_and_below_a_kept_bud_only():
    vine = load_spec(_ROOT / "assets" / "vines" / "trial_small.json")
    gt = gt_cuts(vine)
    def cut(organ, s, rule) -> CutRequest:  # a labelled estimated cut (its point does not count here)
        return CutRequest("clean", (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), rule=rule, organ=organ, s_m=s)

    exact = [cut(g["organ"], g["s"], g["rule"]) for g in gt]
    assert bench.damaging_estimates(vine, exact, gt) == []  # the exact cuts keep what they keep
    node = next(g for g in gt if g["rule"] == "spur:node")
    cordon = next(o for o in vine.organs if o.type == "main_cordon")
    cuts = exact + [cut(node["organ"], node["window"]["s_min"] - 0.01, "spur:node"),  # takes bud 2
                    cut(cordon.id, 0.1, "clean"),
                    cut(node["organ"], node["window"]["s_max"] - 0.001, "spur:node"),  # in window
                    cut(None, None, "clean")]  # not on any organ: not judged
    assert bench.damaging_estimates(vine, cuts, gt) == [len(exact), len(exact) + 1]
