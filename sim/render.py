"""Render RGB, depth and exact instance ground truth of a vine scene from the RGB-D camera.

One :class:`SceneRenderer` holds one compiled model and one GL context and
renders any number of views of it in two passes each: colour + depth, then
segmentation. :func:`render_vine` is the
one-shot path (spec -> scene -> one view); :func:`render_scene` renders a scene
someone else compiled (e.g. with a robot attached: robot geoms are background
in the instance image). Files: :func:`write_render`. See ``docs/camera.md``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sim import gl

gl.ensure_backend()

import cv2  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from sim.annotate import coco_single, instance_image  # noqa: E402
from sim.camera import CameraModel, camera_for_vine, mujoco_camera_pose  # noqa: E402
from sim.noise import DepthNoise, apply_depth_noise, quantize  # noqa: E402
from sim.scene import CAMERA_NAME, build_scene, geom_maps  # noqa: E402
from sim.spec import VineSpec  # noqa: E402
from vbcommon.files import atomic_write_text  # noqa: E402

#: Largest depth a 16-bit millimetre PNG holds (m).
MAX_PNG_DEPTH_M = 65.535
#: Per-view lighting jitter (dataset domain randomization): light gain and camera
#: response (exposure and white balance), uniform ranges.
LIGHT_GAIN = (0.6, 1.3)
EXPOSURE_GAIN = (0.85, 1.15)
WHITE_BALANCE_GAIN = (0.95, 1.05)


@dataclass
class RenderResult:
    """One rendered view. Images are H x W; depths in metres along the optical axis (0 = no data)."""

    rgb: np.ndarray  # uint8 (H, W, 3)
    depth_m: np.ndarray  # float32, noisy (or exact rounded to mm with noise off)
    depth_true_m: np.ndarray  # float32, exact renderer depth, 0 where nothing was hit
    instances: np.ndarray  # uint16, 0 = background, 1..N = coco annotations' instance_index
    coco: dict[str, Any]
    camera: CameraModel
    vine: VineSpec


def prepare_model(model: mujoco.MjModel, width: int, height: int, shadows: bool = False) -> None:
    """Set the model's render-only settings for fast, exact ground truth (call before a Renderer is made).

    No multisampling: blended edge colours would decode to wrong segmentation ids.
    Shadows off by default: the shadow pass cost ~4x the colour pass on this CPU.
    """
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
    model.vis.quality.offsamples = 0
    if not shadows:
        model.vis.quality.shadowsize = 0
        model.light_castshadow[:] = 0


class SceneRenderer:
    """Renders views of one compiled model at a fixed image size, reusing one GL context.

    Changes the model's visual settings (see :func:`prepare_model`) and, per view,
    the ``rgbd`` camera's ``cam_fovy`` and the data's ``cam_xpos``/``cam_xmat``
    (derived fields that the next ``mj_forward`` recomputes).
    """

    def __init__(self, model: mujoco.MjModel, width: int, height: int, *, shadows: bool = False):
        self.model = model
        self.width, self.height = int(width), int(height)
        self.cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME)
        if self.cam_id < 0:
            raise ValueError(f"the model has no camera named '{CAMERA_NAME}' (sim.scene.build_world_spec adds it)")
        prepare_model(model, self.width, self.height, shadows)
        gl.ensure_backend()
        from mujoco.rendering.classic import gl_context

        self._gl = gl_context.GLContext(self.width, self.height)
        self._gl.make_current()
        self._ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._ctx)
        self._ctx.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._scene = mujoco.MjvScene(model, maxgeom=max(1000, 2 * model.ngeom))
        self._option = mujoco.MjvOption()
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = self.cam_id
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self._light_diffuse = model.light_diffuse.copy()
        self._light_ambient = model.light_ambient.copy()
        self._geom_maps = geom_maps(model)

    def close(self) -> None:
        if self._ctx is not None:
            self._gl.make_current()
            self._ctx.free()
            self._gl.free()
            self._ctx = None

    def __enter__(self) -> "SceneRenderer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _place_camera(self, data: mujoco.MjData, camera: CameraModel) -> None:
        if (camera.width, camera.height) != (self.width, self.height):
            raise ValueError(f"camera is {camera.width} x {camera.height} px, renderer {self.width} x {self.height}")
        pos, R = mujoco_camera_pose(camera.world_from_camera)
        self.model.cam_fovy[self.cam_id] = camera.fovy_deg
        self.model.cam_sensorsize[self.cam_id] = 0.0  # fovy mode: centred principal point, fx = fy
        data.cam_xpos[self.cam_id] = pos
        data.cam_xmat[self.cam_id] = R.ravel()

    def _set_lighting(self, rng: np.random.Generator | None) -> None:
        if rng is None:
            gain = np.ones((self.model.nlight, 1))
        else:
            gain = rng.uniform(*LIGHT_GAIN, size=(self.model.nlight, 1))
        self.model.light_diffuse[:] = np.clip(self._light_diffuse * gain, 0.0, 1.0)
        self.model.light_ambient[:] = np.clip(self._light_ambient * gain, 0.0, 1.0)

    def render_raw(self, data: mujoco.MjData, camera: CameraModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rgb uint8, exact depth float32 m (0 = nothing hit), geom id per pixel int32 (-1 = none)).

        Two GL passes, not the three of ``mujoco.Renderer``: colour and depth are
        read from the same pass (the depth buffer is there anyway), then one
        segmentation pass with each geom drawn in a flat id colour.
        """
        if self._ctx is None:
            raise RuntimeError("SceneRenderer used after close()")
        self._place_camera(data, camera)
        self._gl.make_current()
        m, scn = self.model, self._scene
        mujoco.mjv_updateScene(m, data, self._option, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL.value, scn)
        h, w = self.height, self.width
        rgb = np.empty((h, w, 3), dtype=np.uint8)
        zbuf = np.empty((h, w), dtype=np.float32)
        mujoco.mjr_render(self._rect, scn, self._ctx)
        mujoco.mjr_readPixels(rgb, zbuf, self._rect, self._ctx)
        seg_rgb = np.empty((h, w, 3), dtype=np.uint8)
        flags = scn.flags.copy()
        scn.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 1
        scn.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 1
        try:
            mujoco.mjr_render(self._rect, scn, self._ctx)
            mujoco.mjr_readPixels(seg_rgb, None, self._rect, self._ctx)
        finally:
            np.copyto(scn.flags, flags)
        # Id colour = segid + 1 in 24-bit RGB (0 = nothing drawn); map segid -> geom id.
        seg = seg_rgb.astype(np.int32)
        seg = seg[..., 0] | (seg[..., 1] << 8) | (seg[..., 2] << 16)
        lut = np.full(scn.ngeom + 2, -1, dtype=np.int32)
        for g in scn.geoms[: scn.ngeom]:
            if g.segid >= 0 and g.objtype == mujoco.mjtObj.mjOBJ_GEOM:
                lut[g.segid + 1] = g.objid
        geom_ids = lut[np.minimum(seg, scn.ngeom + 1)]
        # Depth buffer -> metric z along the optical axis (the projection mujoco.Renderer inverts).
        near = np.float64(m.vis.map.znear * m.stat.extent)
        far = np.float64(m.vis.map.zfar * m.stat.extent)
        c = 0.5 * (far + near) / (far - near) - 0.5
        d = far * near / (far - near)
        depth = (d / (zbuf.astype(np.float64) + c)).astype(np.float32)
        depth[geom_ids < 0] = 0.0
        # GL rows run bottom to top.
        return np.ascontiguousarray(rgb[::-1]), np.ascontiguousarray(depth[::-1]), np.ascontiguousarray(geom_ids[::-1])

    def render(self, data: mujoco.MjData, camera: CameraModel, vine: VineSpec, rng: np.random.Generator,
               noise: bool | DepthNoise = True, randomize_lighting: bool = False) -> RenderResult:
        """One view: images, exact and noisy depth, instance image and COCO, all draws from ``rng``."""
        self._set_lighting(rng if randomize_lighting else None)
        rgb, depth_true, geom_ids = self.render_raw(data, camera)
        if randomize_lighting:
            gain = rng.uniform(*EXPOSURE_GAIN) * rng.uniform(*WHITE_BALANCE_GAIN, size=3)
            rgb = np.clip(rgb.astype(np.float32) * gain + 0.5, 0, 255).astype(np.uint8)
        instances, table = instance_image(geom_ids, *self._geom_maps, vine)
        if noise:
            params = noise if isinstance(noise, DepthNoise) else DepthNoise()
            # Objects for the thin-structure test: vine instances, then every other geom on its own.
            labels = np.where(instances > 0, instances.astype(np.int64),
                              np.where(geom_ids >= 0, geom_ids.astype(np.int64) + len(table) + 1, 0))
            depth = apply_depth_noise(depth_true, labels, rng, params)
        else:
            depth = quantize(depth_true, camera.depth_scale)
        depth[depth > MAX_PNG_DEPTH_M] = 0.0
        return RenderResult(rgb, depth, depth_true, instances, coco_single(instances, table), camera, vine)


def render_scene(scene: Any, camera: CameraModel, rng: np.random.Generator, noise: bool | DepthNoise = True,
                 *, data: mujoco.MjData | None = None) -> RenderResult:
    """One view of a compiled scene (``scene.model``, ``scene.vine``), e.g. with a robot attached.

    ``data`` is the current state (a fresh ``MjData`` after ``mj_forward`` if None).
    For many views of one model keep a :class:`SceneRenderer` instead.
    """
    if data is None:
        data = mujoco.MjData(scene.model)
        mujoco.mj_forward(scene.model, data)
    with SceneRenderer(scene.model, camera.width, camera.height) as renderer:
        return renderer.render(data, camera, scene.vine, rng, noise)


def render_vine(vine: VineSpec, rng: np.random.Generator, *, width: int | None = None, height: int | None = None,
                noise: bool | DepthNoise = True, camera: CameraModel | None = None) -> RenderResult:
    """Build the vine's scene and render one view from ``camera`` (default: :func:`sim.camera.camera_for_vine`).

    Size: ``width``/``height`` (px), else the spec's camera block, else 640 x 480.
    Draws, in order, from ``rng``: the scene, the camera jitter, the depth noise.
    """
    scene = build_scene(vine, rng)
    cam = camera if camera is not None else camera_for_vine(vine, rng, width, height)
    return render_scene(scene, cam, rng, noise)


def depth_png(depth_m: np.ndarray, depth_scale: float) -> np.ndarray:
    """Depth (m) -> 16-bit counts of ``depth_scale`` m (0 = no data)."""
    counts = np.round(np.asarray(depth_m, dtype=np.float64) / depth_scale)
    counts[(counts < 0) | (counts > 65535)] = 0
    return counts.astype(np.uint16)


def write_render(result: RenderResult, out_dir: str | Path) -> None:
    """Write rgb.png, depth.png (16-bit mm), instances.png (16-bit), annotations.json, camera.json, vine.json."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for name, img in (("rgb.png", cv2.cvtColor(result.rgb, cv2.COLOR_RGB2BGR)),
                      ("depth.png", depth_png(result.depth_m, result.camera.depth_scale)),
                      ("instances.png", result.instances)):
        if not cv2.imwrite(str(out / name), img):
            raise OSError(f"{out / name}: cannot write")
    atomic_write_text(out / "annotations.json", json.dumps(result.coco) + "\n")
    atomic_write_text(out / "camera.json", json.dumps(result.camera.to_json(), indent=1) + "\n")
    atomic_write_text(out / "vine.json", result.vine.to_json())
