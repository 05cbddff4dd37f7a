"""Geometric room for parent cuts: can the open shear sit on a spur above its basal cane at all?

    python benchmarks/parent_cut_room.py [--seeds 2000:2010] [--set key=value ...]

For each ground-truth parent cut on a spur (vinebench.evaluation.ground_truth: the spur cut above its
basal cane), its window (from the basal cane's surface to 4 cm beyond or the next cane's
surface) is sampled at 6 points. At each, the
shear alone (no arm) is placed with its blade plane square to the spur (or tilted 15 or 25
degrees about the tool's y and z axes), turned about the spur by -90..90 degrees from the
approach along world +y (the camera and robot side), and checked against the kept basal cane
(its first 15 cm as spheres along the centreline): a position is clear when no blade or the
housing comes within 1 mm of it and none of it lies between the open blades. Prints, per
cut, which of the 6 points have a clear position, and how many cuts have one anywhere.
The shear's boxes come from its :class:`control.tool_spec.ToolSpec` (the default bypass25); the robot arm, the other
wood and the approach path are left out, so this is an upper bound on what the planner finds.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from control.description import SHEAR  # noqa: E402
from control.tool_spec import ToolSpec  # noqa: E402
from sim.generator import generate  # noqa: E402
from vinebench.evaluation.ground_truth import gt_cuts_and_regions  # noqa: E402
from vinebench.io import parse_seed_range  # noqa: E402


def shear_boxes(shear: ToolSpec) -> list[tuple[np.ndarray, np.ndarray]]:
    """(centre, half-size) [m] of the tool's boxes (the body's, the open moving blade's) in the tool frame
    (x blade-plane normal, y closing direction, z approach; origin at the cutting point)."""
    to_tool = -np.asarray(shear.tool_frame_m)
    pivot = np.asarray(shear.moving.origin_m)
    return ([(np.asarray(s.centre_m) + to_tool, np.asarray(s.size_m) / 2) for s in shear.body.shapes if s.type == "box"]
            + [(np.asarray(s.centre_m) + pivot + to_tool, np.asarray(s.size_m) / 2)
               for s in shear.moving.shapes if s.type == "box"])


def _box_distance(p: np.ndarray, centre: np.ndarray, half: np.ndarray) -> np.ndarray:
    d = np.abs(p - centre) - half
    return np.linalg.norm(np.maximum(d, 0.0), axis=-1) + np.minimum(d.max(axis=-1), 0.0)


def clear_poses(centre: np.ndarray, axis: np.ndarray, pts: np.ndarray, radii: np.ndarray, shear: ToolSpec,
                turns_deg=range(-90, 91, 15), tilts_deg=(0.0, 15.0, 25.0), margin_m: float = 0.001) -> int:
    """Number of shear placements at ``centre`` (blade-plane normal ``axis``) clear of the wood ``pts``, ``radii``."""
    boxes = shear_boxes(shear)
    blade = shear.moving.shapes[0].size_m  # the moving blade's box: thickness, width, length
    jaw_lo = shear.moving.origin_m[2] - shear.tool_frame_m[2]  # [m] the jaw along z, pivot to blade tips
    jaw_hi = jaw_lo + blade[2]
    z0 = np.array([0.0, 1.0, 0.0]) - axis[1] * axis
    z0 /= np.linalg.norm(z0)
    n = 0
    for turn in turns_deg:
        z = pin.exp3(axis * np.deg2rad(turn)) @ z0
        R0 = np.stack([axis, np.cross(z, axis), z], axis=1)
        for tilt in tilts_deg:
            for tilt_axis in (np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])):
                for sign in ((1.0, -1.0) if tilt else (1.0,)):
                    p = (pts - centre) @ (R0 @ pin.exp3(tilt_axis * np.deg2rad(sign * tilt)))
                    if min((_box_distance(p, c, h) - radii).min() for c, h in boxes) <= margin_m:
                        continue
                    in_jaw = ((np.abs(p[:, 0]) < blade[0] + radii) & (np.abs(p[:, 1]) < shear.jaw_opening_m / 2)
                              & (p[:, 2] > jaw_lo) & (p[:, 2] < jaw_hi))
                    n += not in_jaw.any()
    return n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="2000:2010")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="generator style override")
    args = ap.parse_args()
    overrides = dict(kv.split("=", 1) for kv in args.set)
    total = clear = 0
    for seed in parse_seed_range(args.seeds):
        vine = generate(seed, overrides=overrides)
        cuts, regions = gt_cuts_and_regions(vine)
        basal = {r.region: r.basal_cane for r in regions}
        for cut in cuts:
            spur = vine.organ(cut["organ"])
            if not cut["rule"].endswith(":parent") or spur.type != "spur":
                continue
            kept = vine.organ(basal[cut["region"]])
            lo, hi = cut["window"]["s_min"], cut["window"]["s_max"]
            s_kept = np.linspace(0.0, min(kept.length, 0.15), 150)
            pts = np.array([kept.point_at(s) for s in s_kept])
            radii = np.array([kept.radius_at(s) for s in s_kept])
            marks = "".join("x" if clear_poses(spur.point_at(s), spur.tangent_at(s), pts, radii, SHEAR) else "."
                            for s in np.linspace(lo, hi, 6))
            total += 1
            clear += "x" in marks
            print(f"seed {seed} spur {spur.id}: window [{lo:.3f}, {hi:.3f}] m  {marks}")
    print(f"parent cuts with a clear shear position somewhere in their window: {clear} / {total}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
