"""Property-based fuzzing of the vine spec validator: whatever a spec holds, ``VineSpec.from_dict`` and
``load_spec`` return a vine or raise :class:`SpecError` in one line, print no warning, and a vine they
accept builds its MuJoCo scene and renders.

Mutants come from ``benchmarks/spec_mutants.py`` (the mutator ``benchmarks/fuzz_cli.py`` runs through the
commands), driven by Hypothesis (derandomized: the same examples every run; ``VINEBENCH_FUZZ_SCALE=10``
tries ten times as many). Every input that once crashed or hung a command is kept in
``tests/data/fuzz/`` and replayed by :func:`test_saved_crash_inputs_load_or_are_refused`.
"""

from __future__ import annotations

import importlib.util
import json
import os
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sim.spec import SpecError, VineSpec, load_spec

ROOT = Path(__file__).resolve().parents[1]
SAVED = Path(__file__).parent / "data" / "fuzz"

_spec = importlib.util.spec_from_file_location("spec_mutants", ROOT / "benchmarks" / "spec_mutants.py")
spec_mutants = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(spec_mutants)

#: Examples per test; VINEBENCH_FUZZ_SCALE=10 runs ten times as many (and as long).
SCALE = float(os.environ.get("VINEBENCH_FUZZ_SCALE", "1"))


def _fuzz(n: int) -> settings:
    return settings(max_examples=int(n * SCALE), deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


MINIMAL, TRIAL_SMALL = spec_mutants.base_specs()


class DrawChooser:
    """:class:`spec_mutants.Chooser` on Hypothesis' ``data``: every choice is a draw, so failures shrink."""

    def __init__(self, data):
        self.data = data

    def integer(self, lo: int, hi: int) -> int:
        return self.data.draw(st.integers(lo, hi))


def _from_dict(data) -> VineSpec | None:
    """The vine, or None when refused; anything but a one-line SpecError, or any warning, fails the test."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            return VineSpec.from_dict(data)
        except SpecError as exc:
            assert str(exc) and "\n" not in str(exc), repr(str(exc))
            return None


def _load(path: Path) -> VineSpec | None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            return load_spec(path)
        except SpecError as exc:
            assert str(exc) and "\n" not in str(exc), repr(str(exc))
            return None


@_fuzz(1000)
@given(st.data())
def test_mutants_of_the_minimal_example_load_or_are_refused(data):
    _from_dict(spec_mutants.mutate(DrawChooser(data), MINIMAL))


@pytest.mark.slow
@_fuzz(1000)
@given(st.data())
def test_mutants_of_trial_small_load_or_are_refused(data):
    vine = _from_dict(spec_mutants.mutate(DrawChooser(data), TRIAL_SMALL))
    if vine is not None:  # what is accepted survives its own file form (the commands write vine.json)
        with tempfile.TemporaryDirectory() as tmp:
            f = Path(tmp) / "vine.json"
            f.write_text(vine.to_json())
            _load(f)


@_fuzz(300)
@given(st.data())
def test_byte_mutants_of_a_spec_file_load_or_are_refused(data):
    ch = DrawChooser(data)
    base = spec_mutants.to_bytes(spec_mutants.mutate(ch, TRIAL_SMALL if ch.integer(0, 1) else MINIMAL))
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "vine.json"
        f.write_bytes(spec_mutants.mutate_bytes(ch, base))
        _load(f)


@pytest.mark.slow
@_fuzz(30)
@given(st.data())
def test_accepted_mutants_build_their_scene_and_render(data):
    from sim.render import render_vine

    ch = DrawChooser(data)
    for _ in range(20):  # about one mutant in four is accepted
        vine = _from_dict(spec_mutants.mutate(ch, TRIAL_SMALL if ch.integer(0, 1) else MINIMAL))
        if vine is not None:
            break
    else:
        return
    r = render_vine(vine, np.random.default_rng(0), width=160, height=120)
    assert np.isfinite(r.camera.world_from_camera).all()


def _saved() -> list[Path]:
    return sorted(p for p in SAVED.iterdir() if p.is_file() and p.suffix in (".json", ".bin"))


@pytest.mark.parametrize("path", _saved(), ids=lambda p: p.name)
def test_saved_crash_inputs_load_or_are_refused(path):
    vine = _load(path)
    if vine is not None:
        from sim.scene import build_scene

        build_scene(vine, np.random.default_rng(0))
