"""Pruning policy: every threshold and parameter of the modelling and pruning stages.

Defaults follow the seed paper (sections "Grapevine Plant Modeling Algorithm" and
"Pruning Points Detection") with the values of ``docs/pruning.md``. A policy file is
TOML or JSON with the same keys as :class:`Policy` (nested tables for the
connection parameters); unknown keys are refused so a typo cannot pass silently.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vbcommon.files import InputError, read_config_file


class PolicyError(ValueError):
    """A policy file or value that cannot be used; the message names the key and the fix."""


#: [m] :attr:`Policy.vigor_doubt_m` for a segmenter that names none (the renderer's exact masks among
#: them): chosen on development vines, oracle trials among them (docs/pruning.md).
VIGOR_DOUBT_M = 0.0002
#: [m] :attr:`Policy.bud_front_tol_m` for exact masks (the renderer's), where no segmenter sets its own.
BUD_FRONT_TOL_M = 0.006
#: :attr:`Policy.junction_depth_ratio` for exact masks (the renderer's), where no segmenter sets its own.
JUNCTION_DEPTH_RATIO = 1.0


@dataclass(frozen=True)
class ConnectionParams:
    """Parameters of the paper's Algorithm 1 for one kind of connection.

    dilation: kernel size [px] of one dilation step; max_iter: dilation steps tried;
    n_slots: the child mask is cut into this many horizontal slots (top to bottom) and
    the overlap with the lowest parent must lie in the last (n-th) one;
    include_top: if no lowest connection is found, retry with the highest parent and
    the first slot (organs growing downward from the parent's underside).
    pick: which of several parents met at the same dilation step an upward organ takes:
    "base" (default), the one nearest the child's base (its lowest pixels; of equally near
    ones, the one overlapped most); "lowest" (the paper), the one whose overlap reaches lowest
    in the image, the first parent on a tie. A cane rising from the top of a spur on an arm
    meets the spur at its foot and the arm beside it, often down to the same row, so "lowest" can
    take the arm while the cane's base lies on the spur. "base" was chosen on development vines
    (oracle), where it found more cuts than "lowest"; the overlap only breaks ties, the
    most-overlapped parent alone (ignoring the base) found far fewer.
    Nodes always take the cane nearest them (:mod:`pruning.connections`), whatever ``pick`` says.
    """

    dilation: int = 3
    max_iter: int = 10
    n_slots: int = 3
    include_top: bool = True
    pick: str = "base"


@dataclass(frozen=True)
class Policy:
    """All pruning-stage settings. Angles in degrees, lengths in metres."""

    # Algorithm 1, per kind of child (section "Grapevine Plant Modeling Algorithm").
    organ_connections: ConnectionParams = field(default_factory=ConnectionParams)
    #: Nodes connect by bounding box (the paper's last paragraph of that section): any slot.
    node_connections: ConnectionParams = field(
        default_factory=lambda: ConnectionParams(dilation=3, max_iter=3, n_slots=1, include_top=False)
    )
    # Region location (paper's location formula): sector angles of the cordon section.
    alpha_dorsal_deg: float = 120.0
    alpha_intermediate_deg: float = 60.0
    alpha_ventral_deg: float = 120.0
    # Growth direction: largest lean from vertical, lateral (along the row) and cross.
    alpha_lateral_deg: float = 35.0
    alpha_cross_deg: float = 35.0
    # Vigor thresholds on the basal cane diameter [m].
    #: Vigor is the mean diameter over this length [m] of cane from its visible origin
    #: (a cane tapers to about half its base diameter, so a whole-cane mean would
    #: judge long canes thinner than short ones of the same base).
    vigor_length_m: float = 0.06
    min_vigor_m: float = 0.006
    max_vigor_m: float = 0.014
    #: [m] a vigor measured from images this little under ``min_vigor_m`` still counts as in range
    #: (the exact model keeps the threshold): a base-bud cut on a cane the rule keeps takes its
    #: kept buds, a spur left on a thin cane takes nothing (docs/pruning.md). None (the default): the
    #: segmenter's own margin (:meth:`for_segmenter`: its ``vigor_doubt_m``, else :data:`VIGOR_DOUBT_M`);
    #: a number here overrides it.
    vigor_doubt_m: float | None = None
    #: New regions whose origins lie closer than this [m] to an adjacent region compete.
    min_region_distance_m: float = 0.08
    #: Nodes kept on the basal cane (spur and replacement cuts).
    keep_nodes: int = 2
    #: Cut above node N at this distance [m] from node N; None = midway to node N+1.
    node_cut_distance_m: float | None = None
    #: Detected nodes closer than this [m] (in the image, at the cane's depth) to the previous one
    #: are duplicates or a neighbouring cane's bud: of the two, the one nearer the cane's main path
    #: is counted (measured with ``bud_path_tol_px`` set; without it, the first one seen).
    #: Generated internodes are 3-12 cm; 2.5 cm leaves room for a cane leaning towards the
    #: camera (its internodes foreshortened in the image), and a sibling cane's bud about 2 cm past
    #: a node is taken as that node's duplicate rather than counted as the next node (which moves the
    #: cut an internode short, taking a kept bud). Chosen on development vines, oracle and learned.
    min_internode_m: float = 0.025
    #: If set: when the first detected node lies farther from the origin than this
    #: many times the next internode, the first bud is taken as hidden (occluded at
    #: the base) and counted. Off by default: on development vines it misfired about as often
    #: as it helped (a sibling cane's bud at the base).
    hidden_node_ratio: float | None = None
    #: If set: when an internode among the basal cane's first detected nodes is longer
    #: than this many times the next one, a bud hidden in it (behind another cane, a
    #: wire, or its own cane) is counted at its middle: internodes grow from the base,
    #: so an internode about twice its successor holds two. The threshold lies well under 2: the
    #: internode after a hidden bud is itself longer than the two it follows, so the gap they make
    #: reads under twice it; ``missing_node_slack`` keeps out the false fills a lower threshold lets
    #: in. Chosen on development vines, oracle and learned (docs/pruning.md).
    missing_node_ratio: float | None = 1.4
    #: Internodes grow from the base, so a virtual node (``missing_node_ratio``) must leave them growing:
    #: the two halves may be at most this many times the next internode, and the internode before at
    #: most this many times the halves (slack for the image's foreshortening). A sibling's bud just
    #: past a node makes a "next" internode far shorter than half (a node put in the true first
    #: internode takes its bud); one in the third internode halves it behind two long ones. On
    #: development vines (oracle trial views) true fills kept the growth to within a few per cent and
    #: false ones broke it by over half, so 1.3 lies between (docs/pruning.md). None: no check.
    missing_node_slack: float | None = 1.3
    #: Detected nodes scoring below this (the segmenter's confidence, 0-1) are not used. A false
    #: bud shifts the count and the cut lands an internode short, taking a kept bud; a missed
    #: one is often restored by ``missing_node_ratio``. The oracle's scores are 1. Chosen with the
    #: learned segmenter on the val vines of its training seeds (docs/pruning.md).
    min_node_score: float = 0.8
    #: If set: a detected bud farther [px] than its cane's half-width plus this from the cane's main
    #: path in the image (origin to the farthest end, pruning.cane_path) is not counted on it: two
    #: canes merged into one mask (siblings leaving a spur side by side) interleave their buds.
    bud_path_tol_px: float | None = 3.0
    #: If set: a detected bud whose depth (median over its mask) lies more than this [m] behind its
    #: cane's near surface around it (the cane's own pixels within ``bud_depth_radius_px`` of the bud) is
    #: not counted on it: a bud of a cane passing behind, attached by the image alone. A bud on its cane
    #: reads at its near surface, within about a millimetre with the trial's depth noise; 6 mm is 3 sigma
    #: of that noise at 1 m (pruning.depth.axial_sigma_m). On development vines (trial views, oracle and
    #: learned) almost no cane's own bud read that far behind it, while most buds of other canes and many
    #: false detections did (docs/pruning.md). In front is not tested: a learned
    #: cane mask's pixels off the cane read far behind, so true buds read up to cm in front.
    bud_depth_tol_m: float | None = 0.006
    #: A detected bud whose depth lies more than this [m] in front of its cane around it (as for
    #: ``bud_depth_tol_m``; at least 3 sigma of the depth noise there, pruning.pipeline) is not counted on
    #: it: a bud of a cane crossing in front, attached by the image alone (counted as a spur's first
    #: bud, it moves the cut an internode short, which takes the spur's second kept bud).
    #: Unset: the segmenter's own (:meth:`for_segmenter`, :meth:`bud_front_tol`): :data:`BUD_FRONT_TOL_M`
    #: for exact masks; off for the learned segmenter (``bud_front_tol_m`` = 0), whose cane masks run onto
    #: pixels reading far behind, so its true buds read up to cm in front. 0 turns it off. Chosen on
    #: development vines (oracle trial views, buds left attached by the test behind): no cane's own bud
    #: read over 4.5 mm in front of it, many buds of canes crossing in front over 6 mm.
    bud_front_tol_m: float | None = None
    #: A cane whose base, where Algorithm 1 met its parent, reads more than this many parent thicknesses
    #: (the parent's mean diameter) behind that parent passes behind it: the junction is hidden and the
    #: parent is an organ in front, such as an arm crossing the next region's canes in the image. The cane
    #: is connected again without it (twice the dilations), else left an orphan (pruning.pipeline). Unset:
    #: the segmenter's own (:meth:`for_segmenter`, :meth:`junction_depth`): :data:`JUNCTION_DEPTH_RATIO` for
    #: exact masks; off for the learned segmenter (0), on whose masks a right parent reads up to 17 mm in
    #: front of its cane (docs/pruning.md).
    #: 0 turns it off. Chosen on development vines (oracle trial views, canes connected by Algorithm 1):
    #: a cane's base reads under 0.75 thicknesses behind a right parent (under 0.4 behind the cordon),
    #: since it grows from that parent's surface, and behind many wrong ones by over 1.
    junction_depth_ratio: float | None = None
    #: If set: a cane seen for less than this [m] is not taken as its region's basal cane while a
    #: longer one is in the region. A learned segmenter leaves pieces of a few pixels where canes
    #: leave their spur; nearest the cordon of all, such a piece would be the basal cane, its vigor and
    #: lean meaningless, and the base-bud cut it draws takes the cane behind it. Chosen on the learned
    #: segmenter's val vines: fewer base-bud cuts on canes the exact model keeps, with the oracle's cuts
    #: unchanged.
    #: Nor is such a piece cut as one of the region's other canes (pruning.rules, docs/pruning.md):
    #: on those vines that also made fewer cuts below a kept bud.
    min_basal_seen_m: float | None = 0.02
    #: If set: a cane, spur or arm with no parent whose origin lies within this [px] of the far end of a
    #: connected organ of its type, going on in its direction (within 45 deg), is that organ's far part
    #: and is joined to it: a learned segmenter splits a cane where a wire, a bud or another cane crosses
    #: it, and a spur or arm where its class flips along it; the far piece (an organ cannot be its own
    #: type's parent) is otherwise an orphan, with its canes, and the near one too short to cut or without canes.
    join_gap_px: float | None = 8.0
    #: [px] how much wider than the organ a segmenter's masks run, both edges together: vigor takes it off
    #: each row's width before back-projecting it. None (the default): the segmenter's own calibration
    #: (:meth:`for_segmenter`: 0 for the renderer's exact masks, ``LearnedSegmenter.mask_edge_px`` for the
    #: network's); a number here overrides it.
    mask_edge_px: float | None = None
    #: Paper's user distance d [m] from the origin when nodes are missing (at least 15 mm past the
    #: farthest node seen). Generated canes have their first node 1.5-4 cm up and internodes of 3-12 cm
    #: growing from the base: 0.05 m lies short of node 2 (a kept bud removed) on every one of them,
    #: 0.085 m between nodes 2 and 3 on most.
    fallback_distance_m: float = 0.085
    #: Clean cut distance [m] beyond the visible origin of a cane on the cordon (ventral, too close).
    clean_cut_distance_m: float = 0.008
    #: Clean cut distance [m] beyond the visible origin of a region's other canes (rule other_cane:
    #: they leave a spur or arm). The window starts at the parent's surface, and such an origin, seen
    #: at a tangle, lies up to 8 mm too far back: at 8 mm some such cuts fall before the window, at
    #: 12 mm none do and every one keeps over 1 cm to the window's far end (development vines, oracle
    #: trial views). Canes on the cordon are seen to start within a few mm of it, so theirs stay at
    #: :attr:`clean_cut_distance_m`: 12 mm for them too gained oracle trial cuts no more often than it
    #: lost them, and only lost them with the exact points.
    other_cane_distance_m: float = 0.012
    #: Base-bud cut distance [m] beyond the basal cane's origin.
    base_bud_distance_m: float = 0.012
    #: Parent cut distance [m] beyond the basal cane's surface.
    parent_cut_distance_m: float = 0.015
    #: A parent extending less than this [m] beyond its basal cane needs no parent cut.
    min_parent_stub_m: float = 0.015
    #: Pixels searched around a pruning point for depth and mask (pose and move-onto-mask).
    depth_window_px: int = 3
    max_move_px: int = 25
    #: [m] Origin cuts (base-bud, clean) and node cuts take the blade's normal from the organ's mask
    #: within this distance of the cut (its centreline, else for an origin cut its pixels' principal
    #: axis), not from the chord to the first node or endpoint, which misses the axis of a cane curving
    #: out of its parent, or the chord between two buds, which runs across the cane (docs/pruning.md);
    #: None = the chord.
    local_axis_m: float | None = 0.02
    # A cut's room (RuleCut.room), within the windows of pruning.rules.WINDOWS.
    #: [m] taken off a parent cut's room where the next organ on the parent ends it: that gap, measured
    #: in the image from the basal cane's origin to the next organ's, runs long by about this much
    #: (benchmarks/bench_pruning.py --trial-views --rooms measures it).
    next_organ_bias_m: float = 0.003
    #: [m] a fallback cut (too few nodes seen) stays at least this far beyond the farthest node seen.
    fallback_past_node_m: float = 0.015
    # Image measurements.
    #: [px] a bud's depth is compared with its cane's pixels within this radius of the bud's centre
    #: (about 2.4 cm at 1 m: both sides of the cane, past the bud's own few pixels).
    bud_depth_radius_px: int = 15
    #: [px] radius around a cane's junction pixel within which its own and its parent's depths are read.
    junction_depth_radius_px: int = 6
    #: [px] a cross-section whose run comes this close to a bud's or another organ's pixels (or the image
    #: edge) is left out of the centreline fit: there the organ's own mask is cut short on one side.
    centreline_pad_px: int = 2
    #: Fewest clear cross-sections a centreline is fitted to.
    centreline_min_lines: int = 5
    #: [m] an organ bordering a row of an organ's mask this much deeper than the row is behind it and
    #: leaves the edge seen; nearer, or with no depth, it may hide part of the row (vigor's widths).
    occluder_behind_m: float = 0.01
    # Fusion of several views (pruning.multiview).
    #: [m] regions of different views whose 3D origins are closer than this are one region: origins of
    #: one region seen from two views differ by a few mm (depth noise about 2 mm at 1 m, the origin
    #: pixel); distinct regions on the cordon are rarely closer than 3 cm.
    fuse_distance_m: float = 0.03
    #: [px] with several views, a region whose origin is this close to the border of every view that
    #: sees it is a fragment.
    border_margin_px: int = 20
    #: [px] beyond this distance from the border an origin counts as equally well placed, and the
    #: organ pixel count decides.
    far_from_border_px: int = 80

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def for_segmenter(self, segmenter) -> "Policy":
        """This policy with each key of :data:`SEGMENTER_KEYS` (:attr:`mask_edge_px`, :attr:`vigor_doubt_m`,
        :attr:`bud_front_tol_m`, :attr:`junction_depth_ratio`) set from ``segmenter``'s attribute of that
        name (the table's exact-mask default without one), each unless set already."""
        return dataclasses.replace(self, **{
            name: getattr(self, name) if getattr(self, name) is not None else float(getattr(segmenter, name, default))
            for name, default in SEGMENTER_KEYS.items()})

    def _own(self, name: str) -> float:
        """Key ``name`` of :data:`SEGMENTER_KEYS`, or its exact-mask default where no segmenter set it."""
        value = getattr(self, name)
        return SEGMENTER_KEYS[name] if value is None else value

    def vigor_doubt(self) -> float:
        """[m] :attr:`vigor_doubt_m`, or :data:`VIGOR_DOUBT_M` where no segmenter set it."""
        return self._own("vigor_doubt_m")

    def bud_front_tol(self) -> float | None:
        """[m] :attr:`bud_front_tol_m`, :data:`BUD_FRONT_TOL_M` where no segmenter set it, None when 0 (off)."""
        return self._own("bud_front_tol_m") or None

    def junction_depth(self) -> float | None:
        """:attr:`junction_depth_ratio`, :data:`JUNCTION_DEPTH_RATIO` where no segmenter set it, None when 0 (off)."""
        return self._own("junction_depth_ratio") or None


#: Policy keys a segmenter sets for its own masks (:meth:`Policy.for_segmenter`), with the value for exact
#: masks (the renderer's) where it does not.
SEGMENTER_KEYS = {"mask_edge_px": 0.0, "vigor_doubt_m": VIGOR_DOUBT_M, "bud_front_tol_m": BUD_FRONT_TOL_M,
                  "junction_depth_ratio": JUNCTION_DEPTH_RATIO}


def _optional_fields() -> set[str]:
    """Policy keys typed ``float | None`` (None = off)."""
    return {f.name for f in dataclasses.fields(Policy) if "None" in str(f.type)}


def _finite(value: int | float) -> bool:
    try:
        return math.isfinite(value)
    except OverflowError:  # an int beyond float range
        return False


def _coerce(name: str, value: Any, default: Any) -> Any:
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise PolicyError(f"policy key '{name}': expected true or false, got {value!r}")
        return value
    if isinstance(default, int) and not isinstance(default, bool):
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise PolicyError(f"policy key '{name}': expected a non-negative integer, got {value!r}")
        return value
    if default is None or isinstance(default, float):
        if value is None and (default is None or name in _OPTIONAL):
            return None  # JSON null turns an optional setting off
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not _finite(value) or value < 0:
            raise PolicyError(f"policy key '{name}': expected a non-negative number, got {value!r}")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise PolicyError(f"policy key '{name}': expected a string, got {value!r}")
        return value
    raise PolicyError(f"policy key '{name}': unsupported value {value!r}")


_OPTIONAL = _optional_fields()


def policy_from_dict(data: dict[str, Any]) -> Policy:
    """Build a policy from a (partial) mapping; missing keys keep their defaults."""
    if not isinstance(data, dict):
        raise PolicyError("policy: expected a table/object of settings")
    base = Policy()
    kwargs: dict[str, Any] = {}
    fields = {f.name: f for f in dataclasses.fields(Policy)}
    sub_fields = [f.name for f in dataclasses.fields(ConnectionParams)]
    for key, value in data.items():
        if key not in fields:
            raise PolicyError(f"policy key {key!r}: unknown (known keys: {', '.join(fields)})")
        default = getattr(base, key)
        if isinstance(default, ConnectionParams):
            if not isinstance(value, dict):
                raise PolicyError(f"policy key '{key}': expected a table with dilation, max_iter, n_slots, include_top, pick")
            sub = {}
            for k2, v2 in value.items():
                if k2 not in sub_fields:
                    raise PolicyError(f"policy key {f'{key}.{k2}'!r}: unknown (known: {', '.join(sub_fields)})")
                sub[k2] = _coerce(f"{key}.{k2}", v2, getattr(default, k2))
            kwargs[key] = dataclasses.replace(default, **sub)
        else:
            kwargs[key] = _coerce(key, value, default)
    policy = dataclasses.replace(base, **kwargs)
    if abs(policy.alpha_dorsal_deg + policy.alpha_ventral_deg + 2 * policy.alpha_intermediate_deg - 360.0) > 1e-6:
        # The paper's location formula uses α_D and α_V only; the two intermediate sectors are the rest of the circle.
        raise PolicyError("policy keys 'alpha_*_deg': alpha_dorsal + alpha_ventral + 2 alpha_intermediate must be 360")
    if policy.keep_nodes < 1:
        raise PolicyError("policy key 'keep_nodes': must be at least 1")
    if policy.centreline_min_lines < 2:
        raise PolicyError("policy key 'centreline_min_lines': must be at least 2 (a line needs two points)")
    if policy.min_vigor_m >= policy.max_vigor_m:
        raise PolicyError("policy keys 'min_vigor_m'/'max_vigor_m': min must be below max")
    for c in ("organ_connections", "node_connections"):
        if getattr(policy, c).n_slots < 1 or getattr(policy, c).dilation < 1:
            raise PolicyError(f"policy key '{c}': n_slots and dilation must be at least 1")
        if getattr(policy, c).pick not in ("base", "lowest"):
            raise PolicyError(f"policy key '{c}.pick': {getattr(policy, c).pick!r} (use base or lowest)")
    return policy


def load_policy(path: str | Path) -> Policy:
    """Read a ``.toml`` or ``.json`` policy file; :class:`PolicyError` (one line naming the file) for
    anything that is not a usable policy."""
    path = Path(path)
    try:
        data = read_config_file(path)
    except InputError as exc:
        raise PolicyError(f"--policy {path}: {exc}") from None
    try:
        return policy_from_dict(data)
    except PolicyError as exc:
        raise PolicyError(f"--policy {path}: {exc}") from None
