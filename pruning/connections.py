"""Connections between organs: the seed paper's Algorithm 1 ("Compute connections
between two types of organs", section "Grapevine Plant Modeling Algorithm").

For each child the mask is dilated step by step (up to ``max_iter`` times) until it
overlaps a parent mask. Among the overlapping parents the paper takes the *lowest*
one in the image; by default (``ConnectionParams.pick = "base"``) the one nearest the
child's lowest pixels is taken instead (of equally near ones, the one overlapped most):
the same parent except where a cane rises from the top of a spur and the spur's arm runs
beside the cane's foot, often down to the same row.
The connection holds if the overlap lies in the last (n-th) of the
child's ``n_slots`` horizontal slots, i.e. at the child's base for an organ growing
upward. With ``include_top``, children left unconnected are retried with the
*highest* parent and the first slot, for organs growing downward from the
parent's underside. Nodes connect by their bounding box (the paper's last paragraph
of that section); several canes can overlap one (dilated) node box, so among them
the cane whose mask comes nearest the bud's centre is taken (the paper does not
say; "lowest" would pick a cane merely passing by, and canes of one spur run a
pixel or two apart near their base).

Where the paper runs the algorithm once per parent/child type pair, here all
allowed parent types of a child compete in the same label image, so a cane that
touches both a spur and the cordon is not connected twice.
"""

from __future__ import annotations

import cv2
import numpy as np

from pruning.model import PARENT_TYPES, GrapevineItem, PlantModel
from pruning.policy import ConnectionParams


def label_image(parents: list[GrapevineItem], shape: tuple[int, int]) -> np.ndarray:
    """Paper: masks_A[i] <- mask_A * (ID_A[i] + 1), merged into one int32 label image."""
    labels = np.zeros(shape, dtype=np.int32)
    for it in parents:
        if it.mask is not None:
            labels[it.mask] = it.id + 1
    return labels


def _child_region(item: GrapevineItem, use_bbox: bool) -> np.ndarray:
    if not use_bbox:
        return item.mask
    region = np.zeros_like(item.mask)
    u0, v0, u1, v1 = item.bbox
    region[v0 : v1 + 1, u0 : u1 + 1] = True
    return region


def connect_one(
    child: GrapevineItem,
    labels: np.ndarray,
    params: ConnectionParams,
    *,
    use_bbox: bool = False,
    pick: str = "lowest",
) -> tuple[int, np.ndarray] | None:
    """Run Algorithm 1 for one child: (parent id, overlap (K x 2 rows, cols)) or None.

    ``pick``: "lowest" (paper), "base" (the parent nearest the child's lowest pixels, when
    several are met at once; :attr:`ConnectionParams.pick`) or "nearest" (mask nearest the
    child's centre; used for nodes).
    """
    if child.mask is None or not child.mask.any():
        return None
    u0, v0, u1, v1 = child.bbox
    H, W = labels.shape
    pad = params.dilation * (params.max_iter + 1)
    r0, r1 = max(v0 - pad, 0), min(v1 + pad + 1, H)
    c0, c1 = max(u0 - pad, 0), min(u1 + pad + 1, W)
    lab = labels[r0:r1, c0:c1]
    base = _child_region(child, use_bbox)[r0:r1, c0:c1].astype(np.uint8)
    kernel = np.ones((params.dilation, params.dilation), np.uint8)
    h = v1 - v0 + 1
    attempts = [(pick, params.n_slots)]
    if params.include_top:
        attempts.append(("highest", 1))
    for which, slot in attempts:
        mask = base.copy()
        for it in range(params.max_iter + 1):
            if it > 0:
                mask = cv2.dilate(mask, kernel)
            rows, cols = np.nonzero(mask)
            vals = lab[rows, cols]
            hit = vals > 0
            if not hit.any():
                continue
            rows, cols, vals = rows[hit], cols[hit], vals[hit]
            ids = np.unique(vals)
            if which == "nearest":
                cy, cx = (v0 + v1) / 2 - r0, (u0 + u1) / 2 - c0
                near = np.array([np.min((rows[vals == i] - cy) ** 2 + (cols[vals == i] - cx) ** 2) for i in ids])
                chosen = ids[int(np.argmin(near))]
                if len(ids) > 1:
                    # A bud sits on its own cane, which shows on both sides of it; a sibling
                    # passing by touches one side: the cane with the most pixels touching the
                    # bud's own mask (one dilation) wins, the nearest one if none touches.
                    ring = lab[cv2.dilate(child.mask[r0:r1, c0:c1].astype(np.uint8), np.ones((3, 3), np.uint8)) > 0]
                    contact = np.array([np.count_nonzero(ring == i) for i in ids])
                    if contact.max() > 0:
                        chosen = ids[int(np.argmax(contact))]
            elif which == "base" and len(ids) > 1:
                # The parent met nearest the child's base (its lowest pixels, for an organ growing
                # up); of parents equally near, the one the dilated child overlaps most.
                crow, ccol = np.nonzero(base)
                tip_r = crow.max()
                tip_c = ccol[crow == tip_r].mean()
                near = np.array([np.min((rows[vals == i] - tip_r) ** 2 + (cols[vals == i] - tip_c) ** 2) for i in ids])
                count = np.array([np.count_nonzero(vals == i) for i in ids])
                chosen = ids[int(np.argmax(np.where(near == near.min(), count, -1)))]
            else:
                lowest = np.array([rows[vals == i].max() for i in ids])
                highest = np.array([rows[vals == i].min() for i in ids])
                chosen = ids[int(np.argmin(highest))] if which == "highest" else ids[int(np.argmax(lowest))]
            sel = vals == chosen
            inter_rows, inter_cols = rows[sel] + r0, cols[sel] + c0
            # Slot k of n covers child rows [v0 + (k-1) h/n, v0 + k h/n); the overlap's
            # mean row decides, so a few stray pixels do not.
            mean_row = float(inter_rows.mean())
            lo = v0 + (slot - 1) * h / params.n_slots - params.dilation * it
            hi = v0 + slot * h / params.n_slots + params.dilation * it
            if params.n_slots == 1 or lo <= mean_row <= hi:
                return int(chosen) - 1, np.stack([inter_rows, inter_cols], axis=1)
    return None


def connect_model(model: PlantModel, organ_params: ConnectionParams, node_params: ConnectionParams) -> dict[int, np.ndarray]:
    """Connect every item of the model to a parent by Algorithm 1; return the overlaps by child id.

    Items with no parent found stay orphans (reported by the caller).
    """
    items = list(model.items.values())
    shape = next((it.mask.shape for it in items if it.mask is not None), None)
    overlaps: dict[int, np.ndarray] = {}
    if shape is None:
        return overlaps
    labels_by_type: dict[tuple[str, ...], np.ndarray] = {}
    for child in items:
        ptypes = PARENT_TYPES[child.organ_type]
        if not ptypes:
            continue
        if ptypes not in labels_by_type:
            labels_by_type[ptypes] = label_image([it for it in items if it.organ_type in ptypes], shape)
        is_node = child.organ_type == "node"
        res = connect_one(
            child, labels_by_type[ptypes], node_params if is_node else organ_params,
            use_bbox=is_node, pick="nearest" if is_node else organ_params.pick,
        )
        if res is not None:
            model.link(res[0], child.id)
            overlaps[child.id] = res[1]
    return overlaps
