"""One kinematic source for Pinocchio and MuJoCo: the arm's URDF with its gripper
replaced by the pruning shear.

The generated URDF has absolute STL mesh paths (the collision meshes; MuJoCo
cannot read the ``.dae`` visual meshes, and the STLs render well enough), no
``<dynamics>`` (joint damping and friction are not modelled, so the controller's
model and the simulated arm agree exactly), and a ``<mujoco><compiler/>`` block
so MuJoCo keeps every link as a body (``fusestatic="false"``) and the paths as
written (``strippath="false"``). Pinocchio ignores that block.

The tool, from its :class:`control.tool_spec.ToolSpec` (see docs/control.md for the tool frame,
docs/tools.md for the tool file):

* ``shear``: the tool's body (a shear's housing and fixed blade), bolted to the flange (z out of it).
* ``shear_blade``: the moving part (a shear's moving blade, a rotary cutter's bit) on ``shear_joint``,
  revolute or prismatic; 0 is open, ``moving.closed`` is closed.
* ``tool``: the cutting point, fixed; x = blade-plane normal (the organ's axis at
  a cut), z = approach direction (out of the flange), y = the closing direction
  of the moving part's edge is -y.
"""

from __future__ import annotations

import hashlib
import os
import xml.etree.ElementTree as ET
from pathlib import Path

from control.robots import RobotError, RobotInfo, robot_info, robots_dir
from control.tool_spec import DEFAULT_TOOL, Part, Shape, ToolSpec, load_tool
from vbcommon.files import atomic_write_text

PACKAGE_PREFIX = "package://example-robot-data/robots/"
SHEAR_JOINT = "shear_joint"
TOOL_LINK = "tool"
#: The default tool: the 25 mm bypass shear (control/tools/bypass25.json).
SHEAR: ToolSpec = load_tool(DEFAULT_TOOL)

#: URDF limits of the moving part's joint: effort [N m or N] and speed [rad/s or m/s] (the simulated
#: servo, sim.robot, sets the force it really applies).
MOVING_EFFORT = 20.0
MOVING_VELOCITY = 4.0


def _inertia(m: float, shape: Shape) -> tuple[float, float, float]:
    """Principal moments [kg m^2] of mass ``m`` [kg] spread evenly over ``shape`` (a capsule as a cylinder
    of its whole length), about its centre along the tool axes."""
    if shape.type == "box":
        x, y, z = shape.size_m
        return (m * (y * y + z * z) / 12.0, m * (x * x + z * z) / 12.0, m * (x * x + y * y) / 12.0)
    r, length = shape.size_m
    if shape.type == "capsule":
        length += 2.0 * r
    side = m * (3.0 * r * r + length * length) / 12.0
    return (side, side, m * r * r / 2.0)


def _xyz(v) -> str:
    return " ".join(f"{float(a):.9g}" for a in v)


def _add_inertial(link: ET.Element, part: Part) -> None:
    main = part.shapes[0]
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "origin", xyz=_xyz(main.centre_m), rpy="0 0 0")
    ET.SubElement(inertial, "mass", value=f"{part.mass_kg:.9g}")
    ixx, iyy, izz = _inertia(part.mass_kg, main)
    ET.SubElement(inertial, "inertia", ixx=f"{ixx:.9g}", iyy=f"{iyy:.9g}", izz=f"{izz:.9g}", ixy="0", ixz="0", iyz="0")


def _add_geometry(link: ET.Element, centre, kind: str, **size: str) -> None:
    el = ET.SubElement(link, "collision")
    ET.SubElement(el, "origin", xyz=_xyz(centre), rpy="0 0 0")
    ET.SubElement(ET.SubElement(el, "geometry"), kind, **size)


def _add_shape(link: ET.Element, shape: Shape) -> None:
    """The shape's URDF collision elements (URDF has no capsule: a cylinder and its two end spheres)."""
    if shape.type == "box":
        _add_geometry(link, shape.centre_m, "box", size=_xyz(shape.size_m))
        return
    r, length = shape.size_m
    _add_geometry(link, shape.centre_m, "cylinder", radius=f"{r:.9g}", length=f"{length:.9g}")
    if shape.type == "capsule":
        cx, cy, cz = shape.centre_m
        for end in (-length / 2.0, length / 2.0):
            _add_geometry(link, (cx, cy, cz + end), "sphere", radius=f"{r:.9g}")


def _add_part(link: ET.Element, part: Part) -> None:
    _add_inertial(link, part)
    for shape in part.shapes:
        _add_shape(link, shape)


def shear_elements(flange: str, tool: ToolSpec) -> list[ET.Element]:
    """URDF links and joints of the tool, attached to the ``flange`` link."""
    housing = ET.Element("link", name="shear")
    _add_part(housing, tool.body)
    mount = ET.Element("joint", name="shear_mount", type="fixed")
    ET.SubElement(mount, "parent", link=flange)
    ET.SubElement(mount, "child", link="shear")
    ET.SubElement(mount, "origin", xyz="0 0 0", rpy="0 0 0")

    moving = tool.moving
    blade = ET.Element("link", name="shear_blade")
    _add_part(blade, moving)
    hinge = ET.Element("joint", name=SHEAR_JOINT, type=moving.joint)
    ET.SubElement(hinge, "parent", link="shear")
    ET.SubElement(hinge, "child", link="shear_blade")
    ET.SubElement(hinge, "origin", xyz=_xyz(moving.origin_m), rpy="0 0 0")
    ET.SubElement(hinge, "axis", xyz=" ".join(f"{a:g}" for a in moving.axis))
    lo, hi = moving.range
    ET.SubElement(hinge, "limit", lower=f"{lo:g}", upper=f"{hi:.9g}", effort=f"{MOVING_EFFORT:g}",
                  velocity=f"{MOVING_VELOCITY:g}")

    frame = ET.Element("link", name=TOOL_LINK)
    tool_joint = ET.Element("joint", name="tool_joint", type="fixed")
    ET.SubElement(tool_joint, "parent", link="shear")
    ET.SubElement(tool_joint, "child", link=TOOL_LINK)
    ET.SubElement(tool_joint, "origin", xyz=_xyz(tool.tool_frame_m), rpy="0 0 0")
    return [housing, mount, blade, hinge, frame, tool_joint]


def robot_urdf(name: str, tool: ToolSpec | None = None) -> str:
    """The URDF text of robot ``name`` with ``tool`` (default :data:`SHEAR`) in place of its gripper."""
    tool = tool or SHEAR
    info: RobotInfo = robot_info(name)
    root_dir = robots_dir()
    src = root_dir / info.urdf
    if not src.is_file():
        raise RobotError(f"robot {name!r}: URDF {src} missing from example-robot-data")
    root = ET.parse(src).getroot()
    dropped = set(info.drop_links)
    for el in list(root):
        if el.tag in ("gazebo", "transmission"):
            root.remove(el)
        elif el.tag == "link" and el.get("name") in dropped:
            root.remove(el)
        elif el.tag == "joint" and (
            el.find("parent").get("link") in dropped or el.find("child").get("link") in dropped
        ):
            root.remove(el)
    for link in root.iter("link"):
        for vis in link.findall("visual"):
            link.remove(vis)
    for joint in root.iter("joint"):
        for dyn in joint.findall("dynamics") + joint.findall("safety_controller"):
            joint.remove(dyn)
    for mesh in root.iter("mesh"):
        fn = mesh.get("filename", "")
        if fn.startswith(PACKAGE_PREFIX):
            path = root_dir / fn[len(PACKAGE_PREFIX):]
            if not path.is_file():
                raise RobotError(f"robot {name!r}: mesh {path} missing from example-robot-data")
            mesh.set("filename", str(path))
    links = {el.get("name") for el in root.iter("link")}
    if info.flange not in links:
        raise RobotError(f"robot {name!r}: flange link {info.flange!r} not in {src.name}")
    root.extend(shear_elements(info.flange, tool))
    mj = ET.SubElement(root, "mujoco")
    ET.SubElement(mj, "compiler", discardvisual="false", fusestatic="false", strippath="false", balanceinertia="false")
    ET.indent(root, space=" ")
    return ET.tostring(root, encoding="unicode") + "\n"


def cache_dir() -> Path:
    """``$VINEBENCH_CACHE`` or ``~/.cache/vinebench``, for generated robot files."""
    base = os.environ.get("VINEBENCH_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "vinebench"
    )
    return Path(base)


def robot_urdf_file(name: str, tool: ToolSpec | None = None) -> Path:
    """Write :func:`robot_urdf` to the cache (file name keyed by content hash) and return its path."""
    text = robot_urdf(name, tool)
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    path = cache_dir() / "robots" / f"{name}-{digest}.urdf"
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, text)
    return path


__all__ = ["SHEAR", "SHEAR_JOINT", "TOOL_LINK", "robot_urdf", "robot_urdf_file", "shear_elements", "cache_dir"]
