"""Ranges a ``vinebench.vine/1`` spec must keep to (checked by :func:`sim.spec.validate_spec`).

They are wide enough for every generated vine and every hand-written vine in
``assets/vines/``, and tight enough that the scene builder, MuJoCo's compiler, the
renderer, pruning and the trial get sizes, masses and workloads they handle:
radii and segment lengths far above MuJoCo's ``mjMINVAL`` (a 30 um cane gives
non-positive inertias), coordinates small enough that no arithmetic overflows,
counts small enough that a scene compiles in seconds. The table in
docs/vine-spec.md ("Limits") lists the same values.

A range is ``(low, high)``, both included.
"""

from __future__ import annotations

# -- the world box every point of a spec lies in (m, world frame) ----------------------
#: |x| along the row [m]: room for a cordon of 20 m, several vine spacings.
WORLD_ABS_X_M: float = 10.0
#: |y| across the row [m]: the vine near y = 0, a camera up to 5 m in front of it.
WORLD_ABS_Y_M: float = 5.0
#: Height above the ground [m]: above the tallest post and cane tip a trellis carries.
WORLD_Z_M: tuple[float, float] = (0.0, 4.0)

# -- organs ---------------------------------------------------------------------------------
#: ``radius`` and ``tip_radius`` [m]: below the thinnest cane tip (a too-thin cane tapered), above the
#: thickest old cordon; MuJoCo's inertias fail far below the low end.
RADIUS_M: tuple[float, float] = (0.0005, 0.15)
#: Least distance between consecutive polyline points [m]: capsules with positive sizes and inertias.
MIN_SEGMENT_M: float = 0.0005
#: Longest organ, along its polyline [m]: a cordon across the whole world box.
MAX_ORGAN_LENGTH_M: float = 25.0
#: Most wood in a spec, all organs' lengths summed [m]: about 2000 capsule segments of 5 cm, a scene
#: that compiles in seconds.
MAX_TOTAL_LENGTH_M: float = 100.0
#: Most organs in a spec: ten times a vigorous vine's; prune and trial time grows faster than the count.
MAX_ORGANS: int = 500
#: Most points in one organ's polyline (a 20 m cordon every 5 cm is 400).
MAX_POINTS_PER_ORGAN: int = 500
#: Most nodes on one cane (a long cane has some 20), and in a whole spec.
MAX_NODES_PER_CANE: int = 100
MAX_NODES: int = 2000
#: Organ ids: integers 0..MAX_ORGAN_ID, exact in every int32 and float64 that carries an id.
MAX_ORGAN_ID: int = 2**31 - 1

# -- top level ------------------------------------------------------------------------------
#: ``name``: at most this many characters, all printable (it is printed on one line).
MAX_NAME_CHARS: int = 200
#: ``seed``: an integer 0..MAX_SEED, an int64.
MAX_SEED: int = 2**63 - 1

# -- trellis block --------------------------------------------------------------------------
#: Posts in ``post_x``: at least 2 (the wires run between the outermost two), at most this many.
MAX_POSTS: int = 20
#: Least distance between the outermost posts [m]: the wires' length.
MIN_WIRE_SPAN_M: float = 0.1
#: Most catch wires.
MAX_CATCH_WIRES: int = 20
POST_HEIGHT_M: tuple[float, float] = (0.1, 4.0)
POST_RADIUS_M: tuple[float, float] = (0.005, 0.5)
WIRE_RADIUS_M: tuple[float, float] = (0.0002, 0.05)
TRUNK_RADIUS_M: tuple[float, float] = (0.005, 0.5)

# -- scene block ----------------------------------------------------------------------------
#: ``light.dir``: each component within +-this, and the vector at least LIGHT_DIR_MIN_NORM long.
LIGHT_DIR_MAX_ABS: float = 1000.0
LIGHT_DIR_MIN_NORM: float = 0.001
#: Intensities, ambient, texture fractions and colour channels.
UNIT_RANGE: tuple[float, float] = (0.0, 1.0)
#: Distractor rows and vines per row (each vine is ~20 geoms).
DISTRACTOR_ROWS: tuple[int, int] = (0, 10)
DISTRACTOR_VINES_PER_ROW: tuple[int, int] = (0, 20)
ROW_SPACING_M: tuple[float, float] = (0.5, 10.0)
PLANT_SPACING_M: tuple[float, float] = (0.1, 10.0)

# -- camera block ---------------------------------------------------------------------------
#: Least distance between ``position`` and ``look_at`` [m].
MIN_LOOK_DISTANCE_M: float = 0.001
#: Largest deviation of ``world_from_camera``'s rotation from orthonormal, per entry of R R^T - I.
RIGID_TOLERANCE: float = 1e-4

# -- the file -------------------------------------------------------------------------------
#: Largest spec file [bytes]: hundreds of times a generated spec.
MAX_FILE_BYTES: int = 64 * 2**20
#: Deepest nesting of JSON lists and objects (a spec needs 5: the spec, organs, an organ, its points, a point).
MAX_DEPTH: int = 64
#: Longest integer literal [digits]: 19 holds every int64, seeds up to MAX_SEED included.
MAX_INT_DIGITS: int = 19

# -- wood block -----------------------------------------------------------------------------
#: ``wood.cutting_strength_n_per_mm2`` [N per mm^2 of cross-section]: around the cultivars measured
#: (about 10-18) with room for softer and harder wood.
CUTTING_STRENGTH_N_PER_MM2: tuple[float, float] = (1.0, 100.0)
