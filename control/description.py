"""One kinematic source for Pinocchio and MuJoCo: the arm's URDF with its gripper
replaced by the pruning shear.

The generated URDF has absolute STL mesh paths (the collision meshes; MuJoCo
cannot read the ``.dae`` visual meshes, and the STLs render well enough), no
``<dynamics>`` (joint damping and friction are not modelled, so the controller's
model and the simulated arm agree exactly), and a ``<mujoco><compiler/>`` block
so MuJoCo keeps every link as a body (``fusestatic="false"``) and the paths as
written (``strippath="false"``). Pinocchio ignores that block.

The shear (see docs/control.md for the tool frame):

* ``shear``: housing box and the fixed blade, bolted to the flange (z out of it).
* ``shear_blade``: the moving blade, a revolute ``shear_joint`` about shear x at
  the pivot; 0 rad is open (25 mm jaw gap at the cutting point),
  :attr:`ShearSpec.close_angle` is closed (blades past each other: bypass shear).
* ``tool``: the cutting point, fixed; x = blade-plane normal (the organ's axis at
  a cut), z = approach direction (out of the flange), y = the closing direction
  of the moving blade's edge is -y.
"""

from __future__ import annotations

import hashlib
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from control.robots import RobotError, RobotInfo, robot_info, robots_dir
from vbcommon.files import atomic_write_text

PACKAGE_PREFIX = "package://example-robot-data/robots/"
SHEAR_JOINT = "shear_joint"
TOOL_LINK = "tool"


@dataclass(frozen=True)
class ShearSpec:
    """Pruning-shear geometry, in the shear frame (z out of the flange) [m, kg, rad]."""

    jaw_opening: float = 0.025  # [m] gap between the blade edges at the cutting point, open
    capacity: float = 0.020  # [m] largest organ diameter the shear cuts
    tool_offset: float = 0.15  # [m] flange to cutting point along z
    # Blades of a hand pruning shear of this capacity: the pivot 30 mm behind the cutting point and the
    # tips 15 mm past it (5 mm beyond a 20 mm organ centred in the jaw), so the jaw reaches no
    # further into the vine than it must (the cuts beside a spur's kept cane have 2-4 cm of room).
    pivot_z: float = 0.12  # [m] moving-blade pivot along z
    housing_size: tuple[float, float, float] = (0.06, 0.05, 0.10)  # [m] box from z = 0
    housing_mass: float = 0.30  # [kg] housing, motor and fixed blade
    blade_size: tuple[float, float, float] = (0.004, 0.008, 0.045)  # [m] x thickness, y width, z length
    blade_mass: float = 0.06  # [kg] moving blade
    close_angle: float = 0.56  # [rad] moving blade's edge passes the fixed one at the cutting point

    @property
    def mass(self) -> float:
        """[kg] the whole shear (about 0.4 kg with the fixed blade in the housing mass)."""
        return self.housing_mass + self.blade_mass

    # Bypass shear: the blades sit side by side in x, one thickness apart, inner edges +-jaw_opening/2 in y.
    @property
    def fixed_blade_centre(self) -> tuple[float, float, float]:
        """[m] centre of the fixed blade's box in the shear frame."""
        bx, by, bz = self.blade_size
        return (-bx / 2.0 - 0.0005, -(self.jaw_opening / 2.0 + by / 2.0), self.pivot_z + bz / 2.0)

    @property
    def moving_blade_centre(self) -> tuple[float, float, float]:
        """[m] centre of the moving blade's box in its own frame (at the pivot; open at 0 rad)."""
        bx, by, bz = self.blade_size
        return (bx / 2.0 + 0.0005, self.jaw_opening / 2.0 + by / 2.0, bz / 2.0)

    @property
    def housing_centre(self) -> tuple[float, float, float]:
        """[m] centre of the housing box in the shear frame (the box starts at the flange)."""
        return (0.0, 0.0, self.housing_size[2] / 2.0)


SHEAR = ShearSpec()


def _box_inertia(m: float, size: tuple[float, float, float]) -> tuple[float, float, float]:
    x, y, z = size
    return (m * (y * y + z * z) / 12.0, m * (x * x + z * z) / 12.0, m * (x * x + y * y) / 12.0)


def _xyz(v) -> str:
    return " ".join(f"{float(a):.9g}" for a in v)


def _add_inertial(link: ET.Element, m: float, com, size) -> None:
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "origin", xyz=_xyz(com), rpy="0 0 0")
    ET.SubElement(inertial, "mass", value=f"{m:.9g}")
    ixx, iyy, izz = _box_inertia(m, size)
    ET.SubElement(inertial, "inertia", ixx=f"{ixx:.9g}", iyy=f"{iyy:.9g}", izz=f"{izz:.9g}", ixy="0", ixz="0", iyz="0")


def _add_box(link: ET.Element, centre, size, tag: str = "collision") -> None:
    el = ET.SubElement(link, tag)
    ET.SubElement(el, "origin", xyz=_xyz(centre), rpy="0 0 0")
    ET.SubElement(ET.SubElement(el, "geometry"), "box", size=_xyz(size))


def shear_elements(flange: str, shear: ShearSpec = SHEAR) -> list[ET.Element]:
    """URDF links and joints of the shear, attached to the ``flange`` link."""
    fixed_centre, moving_centre = shear.fixed_blade_centre, shear.moving_blade_centre

    housing = ET.Element("link", name="shear")
    _add_inertial(housing, shear.housing_mass, shear.housing_centre, shear.housing_size)
    _add_box(housing, shear.housing_centre, shear.housing_size)
    _add_box(housing, fixed_centre, shear.blade_size)
    mount = ET.Element("joint", name="shear_mount", type="fixed")
    ET.SubElement(mount, "parent", link=flange)
    ET.SubElement(mount, "child", link="shear")
    ET.SubElement(mount, "origin", xyz="0 0 0", rpy="0 0 0")

    blade = ET.Element("link", name="shear_blade")
    _add_inertial(blade, shear.blade_mass, moving_centre, shear.blade_size)
    _add_box(blade, moving_centre, shear.blade_size)
    hinge = ET.Element("joint", name=SHEAR_JOINT, type="revolute")
    ET.SubElement(hinge, "parent", link="shear")
    ET.SubElement(hinge, "child", link="shear_blade")
    ET.SubElement(hinge, "origin", xyz=_xyz((0.0, 0.0, shear.pivot_z)), rpy="0 0 0")
    ET.SubElement(hinge, "axis", xyz="1 0 0")
    ET.SubElement(hinge, "limit", lower="0", upper=f"{shear.close_angle + 0.05:.9g}", effort="20", velocity="4")

    tool = ET.Element("link", name=TOOL_LINK)
    tool_joint = ET.Element("joint", name="tool_joint", type="fixed")
    ET.SubElement(tool_joint, "parent", link="shear")
    ET.SubElement(tool_joint, "child", link=TOOL_LINK)
    ET.SubElement(tool_joint, "origin", xyz=_xyz((0.0, 0.0, shear.tool_offset)), rpy="0 0 0")
    return [housing, mount, blade, hinge, tool, tool_joint]


def robot_urdf(name: str, shear: ShearSpec = SHEAR) -> str:
    """The URDF text of robot ``name`` with the shear in place of its gripper."""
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
    root.extend(shear_elements(info.flange, shear))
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


def robot_urdf_file(name: str, shear: ShearSpec = SHEAR) -> Path:
    """Write :func:`robot_urdf` to the cache (file name keyed by content hash) and return its path."""
    text = robot_urdf(name, shear)
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    path = cache_dir() / "robots" / f"{name}-{digest}.urdf"
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, text)
    return path


__all__ = ["SHEAR", "SHEAR_JOINT", "TOOL_LINK", "ShearSpec", "robot_urdf", "robot_urdf_file", "shear_elements", "cache_dir"]
