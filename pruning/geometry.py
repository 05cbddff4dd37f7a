"""Geometry on spec organs, re-exported for the pruning code (it lives in ``sim.geometry``,
which the generator also uses and which imports no MuJoCo)."""

from sim.geometry import exit_arc_length, project_points

__all__ = ["exit_arc_length", "project_points"]
