"""``vinebench export-mjcf``: write a vine's MuJoCo scene as one self-contained MJCF file.

The file opens in MuJoCo's own viewer (``python -m mujoco.viewer --mjcf scene.xml``);
its textures are MuJoCo builtins, so it references no other file.
"""

from __future__ import annotations

from pathlib import Path

from vinebench.errors import UsageError
from vinebench.io import add_vine_source, load_vine_source


def add_parser(sub) -> None:
    p = sub.add_parser("export-mjcf", help="write the vine's MuJoCo scene (MJCF XML) for the MuJoCo viewer")
    add_vine_source(p)
    p.add_argument("--out", type=Path, required=True, help="output .xml file")
    p.add_argument("--segment-length", type=float, default=None,
                   help="target capsule length along the organs [m], 0.005 to 0.5 (default 0.05)")
    p.add_argument("--youngs-modulus", type=float, default=None,
                   help="Young's modulus of dormant wood [GPa], 0.05 to 50 (default 3.0)")
    p.set_defaults(func=run)


def run(args) -> int:
    import dataclasses

    import numpy as np

    from sim import gl

    gl.ensure_backend()  # before MuJoCo's import; also keeps its log out of the working folder
    from sim.scene import build_world_spec
    from sim.vine_body import WoodParams
    from vinebench.io import check_output_file, write_text_output

    check_output_file(args.out)
    params = WoodParams()
    if args.segment_length is not None:
        if not 0.005 <= args.segment_length <= 0.5:
            raise UsageError(f"--segment-length {args.segment_length}: expected 0.005 to 0.5 m")
        params = dataclasses.replace(params, segment_length_m=args.segment_length,
                                     max_segment_length_m=max(params.max_segment_length_m, args.segment_length))
    if args.youngs_modulus is not None:
        if not 0.05 <= args.youngs_modulus <= 50:
            raise UsageError(f"--youngs-modulus {args.youngs_modulus}: expected 0.05 to 50 GPa")
        params = dataclasses.replace(params, youngs_modulus_pa=args.youngs_modulus * 1e9)
    vine, seed = load_vine_source(args)
    spec = build_world_spec(vine, np.random.default_rng(seed), params)
    model = spec.compile()
    xml = spec.to_xml()
    write_text_output(args.out, xml)
    print(f"{args.out}: {model.nbody} bodies, {model.ngeom} geoms, {model.nv} dofs "
          f"(open with: python -m mujoco.viewer --mjcf {args.out})")
    return 0
