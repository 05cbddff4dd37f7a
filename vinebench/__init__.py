"""vinebench: simulation-in-the-loop testbed for robotic grapevine winter pruning.

The Python API (docs/api.md) is :mod:`vinebench.api`, re-exported here and imported on first use, so
``import vinebench`` stays light: ``vinebench.generate(seed)``, ``vinebench.load_vine(path)``,
``vinebench.render_views(vine, seed)``, ``vinebench.segment(views)``, ``vinebench.prune(vine, seed)``,
``vinebench.prune_views(pairs)``, ``vinebench.run_trial(vine, seed, out)``.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"

API = ("generate", "load_vine", "render_views", "segment", "prune", "prune_views", "run_trial", "PruneFiles")
__all__ = ["__version__", *API]


def __getattr__(name: str):
    if name in API:
        from vinebench import api

        return getattr(api, name)
    raise AttributeError(f"module 'vinebench' has no attribute {name!r}")
