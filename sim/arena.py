"""The static world around a vine: ground, trellis, trunk, background rows, lights, sky.

Everything here is static geometry in the world body. Its look comes from the
spec's ``scene`` block where the generator randomized it, otherwise from the
``rng`` passed in; its layout from the spec's ``trellis`` block, otherwise from
the vine's own extent. Both blocks are optional and every key in them is.

Contact bits (``contype`` / ``conaffinity``; MuJoCo collides two geoms when
``contype_a & conaffinity_b or contype_b & conaffinity_a``):

==========  =========  ============  ==============================
part        contype    conaffinity   touches
==========  =========  ============  ==============================
world       1 (WORLD)  4 (ROBOT)     robot
vine        2 (VINE)   4 (ROBOT)     robot (not vine, not world)
robot       4 (ROBOT)  3 (WORLD|VINE) world, vine (not itself)
==========  =========  ============  ==============================

Vine-vine and vine-wire contacts are off: canes are tied to their wires and
rarely press on each other, and those contacts cost most of the physics time.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from sim.spec import VineSpec

CONTACT_WORLD = 1
CONTACT_VINE = 2
CONTACT_ROBOT = 4

#: Shortest trunk drawn (m), foot to cordon.
MIN_TRUNK_LENGTH_M = 0.001

#: Default bark colours (linear RGB 0..1) per organ type; the scene block may override.
BARK_RGB: dict[str, tuple[float, float, float]] = {
    "main_cordon": (0.33, 0.25, 0.19),
    "arm": (0.38, 0.28, 0.20),
    "spur": (0.45, 0.33, 0.22),
    "cane": (0.55, 0.40, 0.26),
    "node": (0.42, 0.29, 0.18),
}


@dataclass(frozen=True)
class Trellis:
    """Trellis layout (m, world): posts at ``post_x``; the cordon wire at ``cordon_z``, catch wires at ``catch_z``."""

    cordon_z: float
    catch_z: tuple[float, ...]
    post_x: tuple[float, ...]
    post_height: float
    post_radius: float
    wire_radius: float
    wire_x: tuple[float, float]
    wire_y: float
    trunk_base: tuple[float, float]
    trunk_radius: float


def trellis_from_spec(vine: VineSpec) -> Trellis:
    """Read the optional ``trellis`` block, filling gaps from the cordon's shape."""
    t: dict[str, Any] = vine.trellis or {}
    cordon = vine.main_cordon
    lo, hi = vine.bounds()
    cordon_z = float(t.get("cordon_height", np.median(cordon.points[:, 2])))
    catch = t.get("catch_wire_heights", [cordon_z + 0.35, cordon_z + 0.70])
    catch_z = tuple(sorted(float(z) for z in catch))
    x0 = float(min(lo[0], cordon.points[:, 0].min())) - 0.6
    x1 = float(max(hi[0], cordon.points[:, 0].max())) + 0.6
    post_x = tuple(float(x) for x in t.get("post_x", [x0, x1]))
    # the trunk meets the cordon where it rises (x = 0 for generated vines), by default at the cordon's origin
    trunk = t.get("trunk_base", [float(cordon.origin[0]), float(cordon.origin[1])])
    return Trellis(
        cordon_z=cordon_z,
        catch_z=catch_z,
        post_x=post_x,
        post_height=float(t.get("post_height", max((cordon_z,) + catch_z) + 0.15)),
        post_radius=float(t.get("post_radius", 0.04)),
        wire_radius=float(t.get("wire_radius", 0.0015)),
        wire_x=(min(post_x), max(post_x)),
        wire_y=float(t.get("wire_y", np.median(cordon.points[:, 1]))),
        trunk_base=(float(trunk[0]), float(trunk[1])),
        trunk_radius=float(t.get("trunk_radius", max(1.4 * cordon.radius, 0.03))),
    )


def _block(parent: dict[str, Any] | None, key: str) -> dict[str, Any]:
    """``parent[key]`` when it is a JSON object, else {} (every spec block and key is optional)."""
    v = (parent or {}).get(key)
    return v if isinstance(v, dict) else {}


def _rgb(block: dict[str, Any], key: str, default: tuple[float, ...]) -> list[float]:
    v = block.get(key)
    if isinstance(v, (list, tuple)) and len(v) >= 3 and all(isinstance(c, (int, float)) for c in v[:3]):
        return [float(np.clip(c, 0.0, 1.0)) for c in v[:3]]
    return list(default)


def _jitter(rng: np.random.Generator, rgb: tuple[float, ...], amount: float) -> tuple[float, ...]:
    return tuple(float(np.clip(c * (1.0 + amount * rng.uniform(-1, 1)), 0.0, 1.0)) for c in rgb)


def add_materials(spec: mujoco.MjSpec, vine: VineSpec, rng: np.random.Generator) -> dict[str, str]:
    """Bark materials per organ type plus ground, sky, post and wire looks; returns organ type -> material."""
    scene: dict[str, Any] = vine.scene or {}
    bark_block, texture = _block(scene, "bark"), _block(scene, "texture")
    # bark speckle: fraction of texels marked (MuJoCo's "random" mark) and how dark the marks are
    density = float(texture.get("random", 0.25))
    darkening = float(texture.get("mark_scale", 0.7))
    out: dict[str, str] = {}
    for organ_type, base in BARK_RGB.items():
        rgb = _rgb(bark_block, organ_type, _jitter(rng, base, 0.15))
        tex = spec.add_texture(
            name=f"tex/bark/{organ_type}", type=mujoco.mjtTexture.mjTEXTURE_CUBE,
            builtin=mujoco.mjtBuiltin.mjBUILTIN_FLAT, width=64, height=64,
            rgb1=rgb, rgb2=rgb, mark=mujoco.mjtMark.mjMARK_RANDOM, random=density,
            markrgb=[darkening * c for c in rgb],
        )
        mat = spec.add_material(name=f"mat/bark/{organ_type}", rgba=rgb + [1.0], specular=0.05, shininess=0.05)
        mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
        out[organ_type] = mat.name

    soil = _rgb(scene, "ground_rgb", _jitter(rng, (0.36, 0.30, 0.22), 0.25))
    spec.add_texture(
        name="tex/ground", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        width=256, height=256, rgb1=soil, rgb2=[0.9 * c for c in soil],
        mark=mujoco.mjtMark.mjMARK_RANDOM, random=0.2, markrgb=[0.6 * c for c in soil],
    )
    ground = spec.add_material(name="mat/ground", texrepeat=[8, 8], specular=0.0, shininess=0.0)
    ground.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "tex/ground"
    sky_top = _rgb(scene, "sky_rgb", _jitter(rng, (0.55, 0.68, 0.85), 0.15))
    spec.add_texture(
        name="tex/sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        width=256, height=256, rgb1=sky_top, rgb2=[0.92, 0.92, 0.90],
    )
    spec.add_material(name="mat/post", rgba=_rgb(scene, "post_rgb", _jitter(rng, (0.45, 0.42, 0.38), 0.2)) + [1.0])
    spec.add_material(name="mat/wire", rgba=[0.62, 0.63, 0.65, 1.0], specular=0.6, shininess=0.5)
    return out


def _static(geom: mujoco.MjsGeom, material: str) -> mujoco.MjsGeom:
    geom.contype, geom.conaffinity, geom.material, geom.group = CONTACT_WORLD, CONTACT_ROBOT, material, 0
    return geom


def add_trellis(spec: mujoco.MjSpec, vine: VineSpec, trellis: Trellis, bark: dict[str, str]) -> None:
    """Ground, posts, wires and the trunk up to the cordon's origin."""
    wb = spec.worldbody
    cap, cyl = mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER
    _static(wb.add_geom(name="arena/ground", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05]), "mat/ground")
    for i, x in enumerate(trellis.post_x):
        _static(wb.add_geom(name=f"arena/post/{i}", type=cyl, size=[trellis.post_radius, trellis.post_height / 2, 0],
                            pos=[x, trellis.wire_y + trellis.post_radius, trellis.post_height / 2]), "mat/post")
    x0, x1 = trellis.wire_x
    # the cordon wire runs just under the cordon it carries; catch wires in the vine plane
    wires = [("cordon", trellis.cordon_z - vine.main_cordon.radius - trellis.wire_radius)]
    wires += [(f"catch{i}", z) for i, z in enumerate(trellis.catch_z)]
    for name, z in wires:
        _static(wb.add_geom(name=f"arena/wire/{name}", type=cap, size=[trellis.wire_radius, 0, 0],
                            fromto=[x0, trellis.wire_y, z, x1, trellis.wire_y, z]), "mat/wire")
    bx, by = trellis.trunk_base
    cordon = vine.main_cordon
    top = cordon.point_at(cordon.project(np.array([bx, by, trellis.cordon_z]))[0])
    if np.linalg.norm(top - [bx, by, 0.0]) < MIN_TRUNK_LENGTH_M:
        return  # a cordon lying on the ground where the trunk stands: no trunk (MuJoCo refuses a zero-length fromto)
    _static(wb.add_geom(name="arena/trunk", type=cap, size=[trellis.trunk_radius, 0, 0],
                        fromto=[bx, by, 0.0, float(top[0]), float(top[1]), float(top[2])]), bark["main_cordon"])


def add_distractors(spec: mujoco.MjSpec, vine: VineSpec, trellis: Trellis, rng: np.random.Generator,
                    bark: dict[str, str]) -> None:
    """Simplified static vines in the rows behind (y > 0), seen in the background; not annotated."""
    scene: dict[str, Any] = vine.scene or {}
    block = _block(scene, "distractors")
    rows = int(block.get("rows", 2))
    per_row = int(block.get("vines_per_row", 4))
    spacing = float(block.get("row_spacing", 2.5))
    plant = float(block.get("plant_spacing", 1.2))
    cap = mujoco.mjtGeom.mjGEOM_CAPSULE
    wb = spec.worldbody
    xc = 0.5 * (trellis.wire_x[0] + trellis.wire_x[1])
    for row in range(1, rows + 1):
        y = trellis.wire_y + row * spacing
        z = trellis.cordon_z + rng.uniform(-0.05, 0.05)
        offset = rng.uniform(-0.5, 0.5) * plant
        for v in range(per_row):
            name = f"arena/distractor/r{row}/v{v}"
            x = xc + offset + (v - (per_row - 1) / 2) * plant
            _static(wb.add_geom(name=f"{name}/trunk", type=cap, size=[0.035, 0, 0],
                                fromto=[x, y, 0, x, y, z]), bark["main_cordon"])
            _static(wb.add_geom(name=f"{name}/cordon", type=cap, size=[0.025, 0, 0],
                                fromto=[x - 0.45 * plant, y, z, x + 0.45 * plant, y, z]), bark["main_cordon"])
            for c in range(int(rng.integers(3, 7))):
                p = np.array([x + rng.uniform(-0.4, 0.4) * plant, y, z])
                d = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3), 1.0])
                for k in range(3):
                    d = d + rng.normal(0, 0.25, 3) * [1, 0.5, 0.3]
                    q = p + 0.25 * d / np.linalg.norm(d)
                    _static(wb.add_geom(name=f"{name}/c{c}/{k}", type=cap, size=[0.006 - 0.001 * k, 0, 0],
                                        fromto=[*p, *q]), bark["cane"])
                    p = q


def add_lights_and_visual(spec: mujoco.MjSpec, vine: VineSpec, rng: np.random.Generator) -> None:
    """A sun and a fill light, without shadows, and render settings sized for 1280x720 offscreen."""
    scene: dict[str, Any] = vine.scene or {}
    light = _block(scene, "light")
    sun_dir = light.get("dir")
    if not (isinstance(sun_dir, (list, tuple)) and len(sun_dir) == 3):
        sun_dir = [rng.uniform(-0.6, 0.6), rng.uniform(0.2, 0.8), -1.0]
    sun = float(light.get("intensity", rng.uniform(0.55, 0.9)))
    # No shadow maps: they made one colour render ~10x slower on this renderer.
    spec.worldbody.add_light(name="arena/sun", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, dir=list(map(float, sun_dir)),
                             diffuse=[sun, sun, 0.95 * sun], specular=[0.1, 0.1, 0.1], castshadow=False,
                             pos=[0, -2, 4])
    spec.worldbody.add_light(name="arena/fill", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, dir=[0.0, 1.0, -0.3],
                             diffuse=[0.25, 0.25, 0.27], specular=[0, 0, 0], castshadow=False, pos=[0, -3, 1.5])
    amb = float(light.get("ambient", rng.uniform(0.25, 0.4)))
    spec.visual.headlight.ambient = [amb, amb, amb]
    spec.visual.headlight.diffuse = [0.15, 0.15, 0.15]
    spec.visual.headlight.specular = [0.0, 0.0, 0.0]
    q = spec.visual.quality
    q.shadowsize, q.offsamples, q.numslices, q.numstacks, q.numquads = 0, 2, 12, 4, 1
    spec.visual.global_.offwidth = max(spec.visual.global_.offwidth, 1280)
    spec.visual.global_.offheight = max(spec.visual.global_.offheight, 720)
