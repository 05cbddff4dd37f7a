"""Mutants of valid vine specs, for fuzzing the spec validator and the commands behind it.

One mutant is a valid spec with one to three changes: a field replaced by random JSON
(huge and negative integers, NaN, infinities, 1e308, subnormals, strings, lists, nested
objects), a number nudged (scaled, negated, shifted), a key or list item deleted, an organ
duplicated, dropped, retyped or re-identified, or a known ``trellis``/``scene``/``camera``
key or top-level ``seed``/``name`` set to a plausible or an extreme value.

All choices come from a :class:`Chooser`, so the same code serves a seeded
:class:`random.Random` (``benchmarks/fuzz_cli.py``) and Hypothesis (``tests/test_fuzz_spec.py``,
through ``data.draw``, which also shrinks a failing mutant).
"""

from __future__ import annotations

import copy
import json
import math
import random
import sys
from pathlib import Path
from typing import Any, Callable, Protocol, Sequence

ROOT = Path(__file__).resolve().parents[1]
VINES = ROOT / "assets" / "vines"


def base_specs() -> list[dict[str, Any]]:
    """The specs mutants start from: ``assets/vines/example.json`` (the 3-organ "Minimal example" of
    docs/vine-spec.md) and ``assets/vines/trial_small.json``."""
    return [json.loads((VINES / name).read_text()) for name in ("example.json", "trial_small.json")]


class Chooser(Protocol):
    def integer(self, lo: int, hi: int) -> int:
        """A whole number in ``lo..hi`` (both included)."""


class RandomChooser:
    """A :class:`Chooser` backed by ``random.Random(seed)``."""

    def __init__(self, rng: random.Random):
        self.rng = rng

    def integer(self, lo: int, hi: int) -> int:
        return self.rng.randint(lo, hi)


def _pick(ch: Chooser, items: Sequence[Any]) -> Any:
    return items[ch.integer(0, len(items) - 1)]


def _uniform(ch: Chooser, lo: float, hi: float) -> float:
    return lo + (hi - lo) * ch.integer(0, 10_000) / 10_000


# -- random JSON -----------------------------------------------------------------------------
INTERESTING_INTS: tuple[int, ...] = (
    0, 1, -1, 2, 3, 7, 16, 4096, 4097, 10**6, -10**6, 2**31 - 1, 2**31, 2**53 + 1, 2**62, 2**63 - 1, 2**63, 2**64,
    2**70, -2**63, 10**308, 10**309, 10**400, 10**4300, 10**5000,
)
INTERESTING_FLOATS: tuple[float, ...] = (
    0.0, -0.0, 1e-320, 5e-324, -1e-320, 1e-16, 1e-7, 0.0004999, 0.0005, 0.15, 0.1500001, 1e-3, 0.5, 1.0, -1.0,
    3.999, 4.0, 4.0001, 9.99, 10.0001, 1e6, 1e9, 1e154, 1e300, 1e308, -1e308, 1.7976931348623157e308,
    math.inf, -math.inf, math.nan,
)
INTERESTING_STRINGS: tuple[str, ...] = (
    "", "a", "1.0", "NaN", "null", "main_cordon", "cane", "node", "\n", "line\nbreak", "\u2028", "\x00",
    "\u00e9t\u00e9", "\ud83c\udf47", "x" * 300,
)


def random_json(ch: Chooser, depth: int = 0) -> Any:
    """Any JSON value, leaning towards the ones that break parsers and arithmetic."""
    kind = ch.integer(0, 9 if depth < 3 else 6)
    if kind == 0:
        return _pick(ch, (None, True, False))
    if kind == 1:
        return _pick(ch, INTERESTING_INTS)
    if kind == 2:
        return ch.integer(-1000, 1000)
    if kind == 3:
        return _pick(ch, INTERESTING_FLOATS)
    if kind == 4:
        return ch.integer(-10**6, 10**6) / 10 ** ch.integer(0, 9)
    if kind in (5, 6):
        return _pick(ch, INTERESTING_STRINGS)
    if kind == 7:
        return [random_json(ch, depth + 1) for _ in range(ch.integer(0, 4))]
    if kind == 8:
        return [random_json(ch, depth + 1) if ch.integer(0, 3) == 0 else _uniform(ch, -2, 2) for _ in range(3)]
    return {_pick(ch, ("a", "x", "dir", "rows", "id", "radius", "points", "line\nbreak", "\u00e9")): random_json(ch, depth + 1)
            for _ in range(ch.integer(0, 3))}


# -- slots: every (container, key) of a document -------------------------------------------------
def _slots(doc: Any) -> dict[str, list[tuple[Any, Any]]]:
    """Slots grouped by their path with list indices as ``*`` (``organs.*.points.*.*``), so that the
    many coordinates do not crowd out the few other fields when a kind is picked first."""
    out: dict[str, list[tuple[Any, Any]]] = {}
    stack: list[tuple[Any, str]] = [(doc, "")]
    while stack:
        obj, kind = stack.pop()
        items = obj.items() if isinstance(obj, dict) else enumerate(obj)
        for key, v in items:
            k = f"{kind}.{key if isinstance(obj, dict) else '*'}"
            out.setdefault(k, []).append((obj, key))
            if isinstance(v, (dict, list)):
                stack.append((v, k))
    return out


def _pick_slot(ch: Chooser, doc: Any) -> tuple[Any, Any] | None:
    slots = _slots(doc)
    if not slots:
        return None
    kinds = sorted(slots)
    return _pick(ch, slots[_pick(ch, kinds)])


def _nudge(ch: Chooser, v: Any) -> Any:
    """A value near ``v``: numbers scaled or shifted, lists cut or grown, strings changed."""
    if isinstance(v, bool):
        return not v
    if isinstance(v, (int, float)):
        how = ch.integer(0, 4)
        try:  # an int beyond the float range cannot be scaled or shifted by a float
            if how == 0:
                return v * _pick(ch, (0, -1, 1e-3, 0.1, 0.5, 0.9, 1.1, 2, 10, 1e3, 1e9))
            if how == 1:
                return v + _pick(ch, (1e-4, -1e-4, 0.01, -0.01, 0.1, -0.1, 1.0, -1.0, 5.0))
            if how == 2:
                return int(v) if isinstance(v, float) and math.isfinite(v) else float(v)
        except OverflowError:
            return math.inf
        if how == 3:
            return round(_uniform(ch, -3, 3), 4)
        return _pick(ch, INTERESTING_FLOATS + INTERESTING_INTS)
    if isinstance(v, list):
        v = copy.deepcopy(v)
        how = ch.integer(0, 3)
        if how == 0 and v:
            del v[ch.integer(0, len(v) - 1)]
        elif how == 1 and v:
            v.insert(ch.integer(0, len(v)), copy.deepcopy(_pick(ch, v)))
        elif how == 2:
            v.append(random_json(ch, 2))
        else:
            v.reverse()
        return v
    if isinstance(v, str):
        return _pick(ch, INTERESTING_STRINGS)
    if isinstance(v, dict):
        v = copy.deepcopy(v)
        if v:
            del v[_pick(ch, sorted(v))]
        return v
    return random_json(ch)


# -- known block keys: plausible values and extreme ones ----------------------------------------------
def _vec(ch: Chooser, ranges: Sequence[tuple[float, float]]) -> list[float]:
    return [round(_uniform(ch, lo, hi), 4) for lo, hi in ranges]


def _rgb(ch: Chooser) -> list[float]:
    return _vec(ch, [(0, 1)] * 3)


def _world_from_camera(ch: Chooser) -> list[list[float]]:
    x, y, z = _vec(ch, [(-0.5, 0.5), (-2.5, -0.6), (0.8, 1.6)])
    # OpenCV camera looking along +y: x right = world x, y down = world -z, z forward = world +y
    return [[1.0, 0.0, 0.0, x], [0.0, 0.0, 1.0, y], [0.0, -1.0, 0.0, z], [0.0, 0.0, 0.0, 1.0]]


#: (block path, key) -> plausible value maker
KNOWN_KEYS: dict[tuple[str, ...], Callable[[Chooser], Any]] = {
    ("trellis", "cordon_height"): lambda ch: round(_uniform(ch, 0.8, 1.2), 4),
    ("trellis", "catch_wire_heights"): lambda ch: sorted(_vec(ch, [(1.2, 2.2)] * ch.integer(0, 3))),
    ("trellis", "post_x"): lambda ch: [round(_uniform(ch, -1.5, -0.7), 3), round(_uniform(ch, 0.7, 1.5), 3)],
    ("trellis", "post_height"): lambda ch: round(_uniform(ch, 1.5, 2.2), 3),
    ("trellis", "post_radius"): lambda ch: round(_uniform(ch, 0.02, 0.06), 4),
    ("trellis", "wire_radius"): lambda ch: round(_uniform(ch, 0.001, 0.003), 4),
    ("trellis", "wire_y"): lambda ch: round(_uniform(ch, -0.05, 0.05), 4),
    ("trellis", "trunk_base"): lambda ch: _vec(ch, [(-0.2, 0.2), (-0.05, 0.05)]),
    ("trellis", "trunk_radius"): lambda ch: round(_uniform(ch, 0.02, 0.05), 4),
    ("scene", "light", "dir"): lambda ch: _vec(ch, [(-1, 1), (-1, 1), (-1, 0.2)]),
    ("scene", "light", "intensity"): lambda ch: round(_uniform(ch, 0, 1), 3),
    ("scene", "light", "ambient"): lambda ch: round(_uniform(ch, 0, 1), 3),
    ("scene", "bark", "cane"): _rgb,
    ("scene", "bark", "node"): _rgb,
    ("scene", "bark", "main_cordon"): _rgb,
    ("scene", "texture", "random"): lambda ch: round(_uniform(ch, 0, 1), 3),
    ("scene", "texture", "mark_scale"): lambda ch: round(_uniform(ch, 0, 1), 3),
    ("scene", "ground_rgb"): _rgb,
    ("scene", "sky_rgb"): _rgb,
    ("scene", "post_rgb"): _rgb,
    ("scene", "distractors", "rows"): lambda ch: ch.integer(0, 3),
    ("scene", "distractors", "vines_per_row"): lambda ch: ch.integer(0, 6),
    ("scene", "distractors", "row_spacing"): lambda ch: round(_uniform(ch, 1.5, 3.5), 3),
    ("scene", "distractors", "plant_spacing"): lambda ch: round(_uniform(ch, 0.8, 1.6), 3),
    ("camera", "position"): lambda ch: _vec(ch, [(-0.5, 0.5), (-2.5, -0.6), (0.8, 1.6)]),
    ("camera", "look_at"): lambda ch: _vec(ch, [(-0.2, 0.2), (-0.05, 0.05), (0.9, 1.3)]),
    ("camera", "world_from_camera"): _world_from_camera,
    ("camera", "width"): lambda ch: _pick(ch, (160, 320, 640)),
    ("camera", "height"): lambda ch: _pick(ch, (120, 240, 480)),
    ("camera", "jitter"): lambda ch: _pick(ch, (True, False)),
    ("seed",): lambda ch: ch.integer(0, 10**6),
    ("name",): lambda ch: _pick(ch, ("vine", "mutant", "a b c")),
}


def _set_known(ch: Chooser, doc: dict[str, Any]) -> None:
    path = _pick(ch, sorted(KNOWN_KEYS))
    make = KNOWN_KEYS[path]
    how = ch.integer(0, 5)
    value = make(ch) if how < 3 else (_nudge(ch, make(ch)) if how < 5 else random_json(ch))
    block = doc
    for key in path[:-1]:
        if not isinstance(block.get(key), dict):
            block[key] = {}
        block = block[key]
    block[path[-1]] = value
    if path in (("camera", "position"), ("camera", "look_at")) and ch.integer(0, 3) > 0:
        other = "look_at" if path[-1] == "position" else "position"
        block.setdefault(other, KNOWN_KEYS[("camera", other)](ch))


# -- organ-level changes -------------------------------------------------------------------------
def _organ_change(ch: Chooser, doc: dict[str, Any]) -> None:
    organs = doc.get("organs")
    if not isinstance(organs, list) or not organs:
        doc["organs"] = random_json(ch)
        return
    k = ch.integer(0, len(organs) - 1)
    o = organs[k]
    how = ch.integer(0, 5)
    if not isinstance(o, dict):
        organs[k] = random_json(ch)
    elif how == 0:
        o["id"] = _pick(ch, INTERESTING_INTS + (ch.integer(0, 20),))
    elif how == 1:
        ids = [p.get("id") for p in organs if isinstance(p, dict)]
        o["parent"] = _pick(ch, ids + [None, 99, -1, True, "1"])
    elif how == 2:
        o["type"] = _pick(ch, ("main_cordon", "arm", "spur", "cane", "node", "trunk", None))
    elif how == 3 and len(organs) < 12:
        dup = copy.deepcopy(o)
        ids = [p["id"] for p in organs if isinstance(p, dict) and isinstance(p.get("id"), int)]
        dup["id"] = max(ids, default=0) + 1 if ch.integer(0, 3) else _pick(ch, ids or [1])
        organs.append(dup)
    elif how == 4 and len(organs) > 1:
        del organs[k]
    else:
        pts = o.get("points")
        if isinstance(pts, list) and pts and isinstance(pts[-1], list):
            i = ch.integer(0, len(pts) - 1)
            pts.insert(i + 1, copy.deepcopy(pts[i]) if ch.integer(0, 1) else [_nudge(ch, c) for c in pts[i]])


# -- the mutator ---------------------------------------------------------------------------------
def mutate(ch: Chooser, spec: dict[str, Any]) -> Any:
    """A mutant of ``spec`` (not changed): one to three changes, each chosen by ``ch``."""
    doc = copy.deepcopy(spec)
    for _ in range(ch.integer(1, 3)):
        if not isinstance(doc, dict):
            break
        how = ch.integer(0, 9)
        if how in (0, 1, 2):  # a field replaced or nudged
            slot = _pick_slot(ch, doc)
            if slot is None:
                continue
            obj, key = slot
            obj[key] = random_json(ch) if how == 0 else _nudge(ch, obj[key])
        elif how == 3:  # a key or an item deleted
            slot = _pick_slot(ch, doc)
            if slot is not None:
                del slot[0][slot[1]]
        elif how in (4, 5, 6):
            _set_known(ch, doc)
        elif how in (7, 8):
            _organ_change(ch, doc)
        else:  # a whole block replaced
            doc[_pick(ch, ("trellis", "scene", "camera", "organs", "format", "extra"))] = random_json(ch)
    return doc


def mutants(seed: int, n: int, bases: Sequence[dict[str, Any]] | None = None) -> list[Any]:
    """``n`` mutants, alternating over ``bases`` (default :func:`base_specs`), seeded by ``seed``."""
    bases = list(bases) if bases is not None else base_specs()
    ch = RandomChooser(random.Random(seed))
    return [mutate(ch, bases[i % len(bases)]) for i in range(n)]


def to_bytes(doc: Any) -> bytes:
    """``doc`` as JSON bytes, integers of any length included (Python's int-str limit is lifted for it)."""
    limit = sys.get_int_max_str_digits()
    sys.set_int_max_str_digits(0)
    try:
        return json.dumps(doc).encode()
    finally:
        sys.set_int_max_str_digits(limit)


def mutate_bytes(ch: Chooser, text: bytes) -> bytes:
    """A file-level mutant of a spec's bytes: cut short, a byte replaced (bad UTF-8 included),
    a number lengthened to hundreds of digits, or a list nested far too deep."""
    how = ch.integer(0, 3)
    if how == 0:
        return text[: ch.integer(0, len(text))]
    if how == 1:
        i = ch.integer(0, len(text) - 1)
        return text[:i] + bytes([_pick(ch, (0xFF, 0xC0, 0x80, 0x00, ord("["), ord('"')))]) + text[i + 1:]
    if how == 2:
        i = text.find(b"1")
        return text if i < 0 else text[:i] + b"1" * _pick(ch, (20, 309, 4301, 5000)) + text[i:]
    depth = _pick(ch, (65, 1000, 100_000))
    return text.rstrip()[:-1] + b', "deep": ' + b"[" * depth + b"]" * depth + b"}"
