"""Scene build/compile time, physics speed and colour-render cost of generated vine scenes (plain script).

Physics: 2 s of simulated time at the 2 ms step, (a) the vine at rest and
(b) a kinematic bar (robot contact bits) pushing the first cane at 0.05 m/s, as a
shear would; the real-time factor is simulated / wall-clock time. Render: one
colour pass of the ``rgbd`` camera with the scene's settings (no shadow map,
12-slice capsules) against MuJoCo's defaults (4096 shadow map with shadows on,
28 slices, 4x multisampling).

Usage: ``python benchmarks/bench_physics.py [--seeds 0:5] [--no-render]``
"""

from __future__ import annotations

import argparse
import statistics
import time

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout, not an installed copy

from sim import gl

gl.ensure_backend()

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from sim.generator import generate  # noqa: E402
from sim.scene import CONTACT_ROBOT, CONTACT_VINE, CONTACT_WORLD, build_world_spec, scene_from_model  # noqa: E402
from vinebench.io import parse_seed_range  # noqa: E402

SIM_S = 2.0


def _rtf(model: mujoco.MjModel, data: mujoco.MjData, steps: int, before_step=None) -> float:
    t0 = time.perf_counter()
    for i in range(steps):
        if before_step is not None:
            before_step(i)
        mujoco.mj_step(model, data)
    return steps * model.opt.timestep / (time.perf_counter() - t0)


def _render_ms(model: mujoco.MjModel, width: int, height: int, repeats: int = 5) -> float:
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    with mujoco.Renderer(model, height, width) as r:
        r.update_scene(data, camera="rgbd")
        r.render()  # first pass uploads textures and meshes
        t0 = time.perf_counter()
        for _ in range(repeats):
            r.update_scene(data, camera="rgbd")
            r.render()
    return 1000 * (time.perf_counter() - t0) / repeats


def _mujoco_default_visual(model: mujoco.MjModel) -> None:
    q = model.vis.quality
    q.shadowsize, q.offsamples, q.numslices, q.numstacks, q.numquads = 4096, 4, 28, 16, 4
    model.light_castshadow[:] = 1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", default="0:5", help="vine seeds A:B (default 0:5)")
    ap.add_argument("--no-render", action="store_true", help="skip the render timings")
    args = ap.parse_args()
    seeds = parse_seed_range(args.seeds)
    rows = []
    for seed in seeds:
        vine = generate(seed)
        t0 = time.perf_counter()
        spec = build_world_spec(vine, np.random.default_rng(seed))
        t1 = time.perf_counter()
        model = spec.compile()
        t2 = time.perf_counter()
        scene = scene_from_model(model, vine, spec)
        n_caps = sum(len(v) for v in scene.organ_segments.values())
        n_buds = sum(len(v) for v in scene.node_geoms.values())
        steps = int(round(SIM_S / model.opt.timestep))
        data = mujoco.MjData(model)
        rest = _rtf(model, data, steps)

        # push: a bar across the first cane, 2 cm below its middle, moving toward +y
        cane = next(o for o in vine.organs if o.type == "cane")
        p = cane.point_at(0.5 * cane.length)
        tangent = cane.tangent_at(0.5 * cane.length)
        bar_axis = np.cross(tangent, [0.0, 1.0, 0.0])
        bar_axis /= np.linalg.norm(bar_axis)
        pushed = build_world_spec(vine, np.random.default_rng(seed))
        quat = np.zeros(4)
        mujoco.mju_quatZ2Vec(quat, bar_axis)
        bar = pushed.worldbody.add_body(name="bar", mocap=True, pos=list(p - [0.0, 0.05, 0.0]), quat=quat)
        bar.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.01, 0.08, 0],
                     contype=CONTACT_ROBOT, conaffinity=CONTACT_WORLD | CONTACT_VINE)
        pm = pushed.compile()
        pd = mujoco.MjData(pm)
        start = pd.mocap_pos[0].copy()
        contacts = []

        def move(i: int) -> None:
            pd.mocap_pos[0] = start + [0.0, min(i * pm.opt.timestep * 0.05, 0.1), 0.0]
            contacts.append(pd.ncon)

        push = _rtf(pm, pd, steps, move)
        row = dict(seed=seed, build_ms=1000 * (t1 - t0), compile_ms=1000 * (t2 - t1), bodies=model.nbody,
                   capsules=n_caps, buds=n_buds, geoms=model.ngeom, dofs=model.nv, rtf_rest=rest, rtf_push=push,
                   contact_steps=sum(c > 0 for c in contacts) / len(contacts))
        if not args.no_render:
            row["render_ms"] = _render_ms(model, 640, 480)
            row["render720_ms"] = _render_ms(model, 1280, 720)
            _mujoco_default_visual(model)
            row["render_default_ms"] = _render_ms(model, 640, 480)
        rows.append(row)
        print(" ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()), flush=True)

    print(f"\nseeds {seeds.start}:{seeds.stop} ({len(rows)} vines), timestep {model.opt.timestep * 1000:.0f} ms")
    for key, label in [("build_ms", "build_world_spec [ms]"), ("compile_ms", "MjSpec.compile [ms]"),
                       ("capsules", "vine capsules"), ("buds", "bud geoms"), ("dofs", "dofs"),
                       ("rtf_rest", "real-time factor at rest [x]"), ("rtf_push", "real-time factor, bar pushing a cane [x]"),
                       ("contact_steps", "fraction of push steps in contact"),
                       ("render_ms", "colour pass 640x480, scene settings [ms]"),
                       ("render720_ms", "colour pass 1280x720, scene settings [ms]"),
                       ("render_default_ms", "colour pass 640x480, MuJoCo default quality + shadows [ms]")]:
        vals = [r[key] for r in rows if key in r]
        if vals:
            print(f"{label}: mean {statistics.mean(vals):.3g}, min {min(vals):.3g}, max {max(vals):.3g}")


if __name__ == "__main__":
    main()
