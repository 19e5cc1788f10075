"""Procedural assets of the drawer, bowl and object-picking tasks (built here, nothing to redistribute).

Every builder takes a pybullet ``client`` id and returns a body id placed at the world origin; the task places it
with ``p.resetBasePositionAndOrientation``. Local frames (metres):

* **drawer** (:func:`load_drawer`): origin at the centre of the cabinet's footprint on the floor; the tray slides out
  along local **+x** on a prismatic joint (:data:`DRAWER_JOINT`, ``[0, DRAWER_TRAVEL]``), and its grip bar (along
  local y, :data:`HANDLE_HEIGHT` above the floor) faces +x. Cabinet 21 x 23 x 11 cm (x, y, z), tray 20 x 21 x 8.5 cm.
  The cabinet is a fixed base; the tray (0.3 kg) slides against a joint damping of 5 N s/m (it stops ~0.1 s after
  a pull instead of gliding on).
* **bowl** (:func:`load_bowl`): one dynamic rigid body (0.1 kg) made of a base disc and a ring of 16 slanted wall
  plates (all convex, so it can tip over and be pushed), 22 cm across at the rim, 6.9 cm tall (BulletArm's bowl at
  its block-in-bowl scale); body frame at its
  centre of mass, :data:`BOWL_COM_HEIGHT` above the centre of its base.
* **picking objects** (:data:`PICKING_OBJECTS`, :func:`load_picking_object`): small compound shapes (box, cylinder,
  capsule, L, T, dumbbell, sphere) with a known grasp point and the local direction across which a parallel
  gripper should close. Body frame at the centre of mass (``rest_height`` above the floor when resting).

pybullet reports and sets a base's pose as the pose of its inertial frame, so compound bodies are built with the
link frame at the centre of mass: what a task sets with ``resetBasePositionAndOrientation`` is what it reads back.
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
from dataclasses import dataclass

import numpy as np
import pybullet as p

from sb3_symvd.common.atomic import atomic_write

#: Index of the tray's prismatic joint in the drawer body (the only joint).
DRAWER_JOINT = 0
#: Travel of the tray along local +x (m).
DRAWER_TRAVEL = 0.2
#: Cabinet outer size along local x, y, z (m).
CABINET_SIZE = (0.21, 0.23, 0.11)
#: Height of the grip bar's axis above the floor (m).
HANDLE_HEIGHT = 0.05
#: Distance of the grip bar's axis in front of the closed tray's front face (m), along local +x: long enough for
#: the Panda hand (7 cm deep, 3.5 cm above the finger pads) to clear the cabinet top while its closed fingers hook
#: the bar.
HANDLE_STANDOFF = 0.07
#: Local x of the grip bar's axis with the tray closed (front face at +x = CABINET_SIZE[0] / 2).
HANDLE_X = CABINET_SIZE[0] / 2 + HANDLE_STANDOFF

#: Bowl geometry (m) and mass (kg).
BOWL_RIM_RADIUS = 0.11
BOWL_BASE_RADIUS = 0.065
BOWL_HEIGHT = 0.069
BOWL_BASE_THICKNESS = 0.008
BOWL_MASS = 0.1
BOWL_COM_HEIGHT = 0.025

#: Rolling friction of the compound bodies (Bullet combines it with the floor's friction 1): a sphere or dumbbell
#: knocked to 0.5 m/s rolls ~5 cm and stops (with none it rolls on at ~0.2 m/s for seconds, out of the workspace).
ROLLING_FRICTION = 0.003

_WALL = 0.01
_DRAWER_COLOUR = "0.55 0.38 0.22 1"
_TRAY_COLOUR = "0.75 0.6 0.4 1"
_HANDLE_COLOUR = "0.2 0.2 0.2 1"


def _box_xml(
    name: str,
    size: tuple[float, float, float],
    xyz: tuple[float, float, float],
    colour: str,
    visual: bool = True,
    collision: bool = True,
) -> str:
    s = " ".join(f"{v:.4f}" for v in size)
    o = " ".join(f"{v:.4f}" for v in xyz)
    geom = f'<origin xyz="{o}"/><geometry><box size="{s}"/></geometry>'
    xml = ""
    if visual:
        xml += f'<visual name="{name}">{geom}<material name="m_{name}"><color rgba="{colour}"/></material></visual>'
    if collision:
        xml += f'<collision name="{name}">{geom}</collision>'
    return xml


def drawer_urdf() -> str:
    """URDF text of the drawer (see the module docstring for its frame and sizes)."""
    d, w, h = CABINET_SIZE
    t = _WALL
    # The cabinet is drawn as one solid box (what the cameras see of it; fewer shapes render faster) and collides
    # as five walls around the tray's slot.
    cabinet = "".join(
        [
            _box_xml("shell", (d, w, h), (0, 0, h / 2), _DRAWER_COLOUR, collision=False),
            _box_xml("bottom", (d, w, t), (0, 0, t / 2), _DRAWER_COLOUR, visual=False),
            _box_xml("top", (d, w, t), (0, 0, h - t / 2), _DRAWER_COLOUR, visual=False),
            _box_xml("left", (d, t, h - 2 * t), (0, w / 2 - t / 2, h / 2), _DRAWER_COLOUR, visual=False),
            _box_xml("right", (d, t, h - 2 * t), (0, -w / 2 + t / 2, h / 2), _DRAWER_COLOUR, visual=False),
            _box_xml("back", (t, w - 2 * t, h - 2 * t), (-d / 2 + t / 2, 0, h / 2), _DRAWER_COLOUR, visual=False),
        ]
    )
    # Tray frame: origin on top of the cabinet bottom, front face flush with the cabinet front when closed.
    td, tw, th_ = 0.20, 0.21, 0.085
    cx = d / 2 - td / 2
    bar_z = HANDLE_HEIGHT - t
    post_len = HANDLE_STANDOFF
    tray = "".join(
        [
            _box_xml("tray_bottom", (td, tw, t), (cx, 0, t / 2), _TRAY_COLOUR),
            _box_xml("tray_front", (t, tw, th_), (d / 2 - t / 2, 0, th_ / 2), _TRAY_COLOUR),
            _box_xml("tray_back", (t, tw, th_), (cx - td / 2 + t / 2, 0, th_ / 2), _TRAY_COLOUR),
            _box_xml("tray_left", (td, t, th_), (cx, tw / 2 - t / 2, th_ / 2), _TRAY_COLOUR),
            _box_xml("tray_right", (td, t, th_), (cx, -tw / 2 + t / 2, th_ / 2), _TRAY_COLOUR),
            _box_xml("post_left", (post_len, 0.012, 0.012), (d / 2 + post_len / 2, 0.045, bar_z), _HANDLE_COLOUR),
            _box_xml("post_right", (post_len, 0.012, 0.012), (d / 2 + post_len / 2, -0.045, bar_z), _HANDLE_COLOUR),
            _box_xml("bar", (0.015, 0.11, 0.02), (HANDLE_X, 0, bar_z), _HANDLE_COLOUR),
        ]
    )
    return f"""<?xml version="1.0"?>
<robot name="drawer">
  <link name="cabinet">
    <inertial><mass value="2.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    {cabinet}
  </link>
  <link name="tray">
    <inertial><origin xyz="{cx:.4f} 0 0.03"/><mass value="0.3"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.002"/></inertial>
    {tray}
  </link>
  <joint name="tray_slide" type="prismatic">
    <parent link="cabinet"/><child link="tray"/>
    <origin xyz="0 0 {t:.4f}"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="{DRAWER_TRAVEL}" effort="100" velocity="1"/>
    <dynamics damping="5.0" friction="0"/>
  </joint>
</robot>
"""


def _cached_file(text: str, suffix: str) -> str:
    """Write ``text`` once to a per-content file in the temp directory and return its path."""
    digest = hashlib.sha1(text.encode()).hexdigest()[:12]
    folder = os.path.join(tempfile.gettempdir(), "sb3_symvd_assets")
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, f"{digest}{suffix}")
    if not os.path.exists(path):
        with atomic_write(path) as f:  # concurrent workers never read a half-written file
            f.write(text)
    return path


def load_drawer(client: int) -> int:
    """Load the drawer (fixed cabinet, sliding tray) at the origin; return its body id."""
    body = p.loadURDF(_cached_file(drawer_urdf(), ".urdf"), useFixedBase=True, physicsClientId=client)
    for link in (-1, DRAWER_JOINT):
        p.changeDynamics(body, link, lateralFriction=1.0, physicsClientId=client)
    return body


def drawer_opening(client: int, body: int) -> float:
    """How far the tray is pulled out (m), 0 when closed."""
    return float(p.getJointState(body, DRAWER_JOINT, physicsClientId=client)[0])


def handle_pose(client: int, body: int) -> tuple[np.ndarray, np.ndarray]:
    """World position ``(3,)`` of the grip bar's centre (on its axis) and the unit pull direction ``(3,)``."""
    position, orientation = p.getBasePositionAndOrientation(body, physicsClientId=client)
    rotation = np.asarray(p.getMatrixFromQuaternion(orientation)).reshape(3, 3)
    axis = rotation[:, 0]
    local = np.array([HANDLE_X + drawer_opening(client, body), 0.0, HANDLE_HEIGHT])
    return np.asarray(position) + rotation @ local, axis


def close_drawer(client: int, body: int) -> None:
    """Slide the tray back in and stop it."""
    p.resetJointState(body, DRAWER_JOINT, 0.0, 0.0, physicsClientId=client)
    p.setJointMotorControl2(body, DRAWER_JOINT, p.VELOCITY_CONTROL, force=0.0, physicsClientId=client)


@dataclass(frozen=True)
class _Part:
    """One convex piece of a compound body: ``kind`` in {box, cylinder, capsule, sphere}, local pose (xyz, rpy)."""

    kind: str
    size: tuple[float, ...]  # box: full extents; cylinder/capsule: (radius, length); sphere: (radius,)
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def geometry_xml(self) -> str:
        if self.kind == "box":
            return '<box size="{:.4f} {:.4f} {:.4f}"/>'.format(*self.size)
        if self.kind in ("cylinder", "capsule"):
            return f'<{self.kind} radius="{self.size[0]:.4f}" length="{self.size[1]:.4f}"/>'
        if self.kind == "sphere":
            return f'<sphere radius="{self.size[0]:.4f}"/>'
        raise ValueError(f"unknown part kind {self.kind!r}; expected box, cylinder, capsule or sphere")


def _compound_urdf(
    name: str,
    parts: list[_Part],
    mass: float,
    com: tuple[float, float, float],
    inertia: float,
    rgba: tuple[float, float, float, float],
) -> str:
    """URDF text of one rigid link made of convex ``parts`` (a compound shape).

    ``parts`` and ``com`` are given in a frame with the origin on the floor; the link frame of the URDF is moved to
    the centre of mass ``com`` (pybullet's base pose is the inertial frame's pose, so this keeps the two the same).
    ``inertia`` is a diagonal moment (kg m^2) used on all three axes. Contacts: friction 1, and
    :data:`ROLLING_FRICTION` so that round objects do not roll forever once knocked.
    """
    colour = " ".join(f"{v:.3f}" for v in rgba)
    elements = []
    for part in parts:
        xyz = [v - c for v, c in zip(part.xyz, com)]
        origin = '<origin xyz="{:.5f} {:.5f} {:.5f}" rpy="{:.5f} {:.5f} {:.5f}"/>'.format(*xyz, *part.rpy)
        geometry = f"<geometry>{part.geometry_xml()}</geometry>"
        elements.append(f'<visual>{origin}{geometry}<material name="c"><color rgba="{colour}"/></material></visual>')
        elements.append(f"<collision>{origin}{geometry}</collision>")
    return (
        f'<?xml version="1.0"?><robot name="{name}"><link name="base">'
        f'<contact><lateral_friction value="1.0"/><spinning_friction value="0.001"/>'
        f'<rolling_friction value="{ROLLING_FRICTION}"/></contact>'
        f'<inertial><mass value="{mass}"/>'
        f'<inertia ixx="{inertia}" ixy="0" ixz="0" iyy="{inertia}" iyz="0" izz="{inertia}"/></inertial>'
        f"{''.join(elements)}</link></robot>"
    )


def _bowl_parts(n_segments: int = 16) -> list[_Part]:
    base_t = BOWL_BASE_THICKNESS
    wall_t = 0.006
    r0, r1, h = BOWL_BASE_RADIUS, BOWL_RIM_RADIUS, BOWL_HEIGHT
    tilt = math.atan2(r1 - r0, h - base_t)
    slant = math.hypot(r1 - r0, h - base_t)
    r_mid = (r0 + r1) / 2 + wall_t / 2
    width = 2 * math.pi * r_mid / n_segments * 1.08
    parts = [_Part("cylinder", (r0 + wall_t, base_t), (0.0, 0.0, base_t / 2))]
    for i in range(n_segments):
        phi = 2 * math.pi * i / n_segments
        xyz = (r_mid * math.cos(phi), r_mid * math.sin(phi), base_t + (h - base_t) / 2)
        parts.append(_Part("box", (wall_t, width, slant), xyz, (0.0, tilt, phi)))
    return parts


def load_bowl(client: int) -> int:
    """Load the procedural bowl (dynamic, 0.1 kg) at the origin; return its body id."""
    urdf = _compound_urdf("bowl", _bowl_parts(), BOWL_MASS, (0.0, 0.0, BOWL_COM_HEIGHT), 2e-4, (0.3, 0.55, 0.85, 1.0))
    return p.loadURDF(_cached_file(urdf, ".urdf"), physicsClientId=client)


@dataclass(frozen=True)
class PickingObject:
    """A small graspable shape.

    :param name: short name.
    :param parts: the convex pieces, local frame with the origin on the floor.
    :param mass: kg.
    :param com: centre of mass in the local frame.
    :param grasp_xy: local xy of the point to grasp.
    :param grasp_z: height of the grasp point above the floor (m).
    :param grasp_yaw: local yaw of the direction along which the fingers close (across the narrow side), rad.
    :param grip_width: the object's width between the fingers at the grasp (m).
    """

    name: str
    parts: tuple[_Part, ...]
    mass: float
    com: tuple[float, float, float]
    grasp_xy: tuple[float, float]
    grasp_z: float
    grasp_yaw: float
    grip_width: float

    @property
    def rest_height(self) -> float:
        """Height of the body frame (its centre of mass) above the floor when the object rests as built."""
        return self.com[2]

    @property
    def grasp_offset(self) -> tuple[float, float, float]:
        """The grasp point in the body frame (centre of mass at the origin)."""
        return (self.grasp_xy[0] - self.com[0], self.grasp_xy[1] - self.com[1], self.grasp_z - self.com[2])


_LYING = (math.pi / 2, 0.0, 0.0)  # long axis along local y

#: The object set of object picking (one is drawn per episode): footprints of 2.4-9 cm, 3.6-7 cm tall, 50-80 g.
PICKING_OBJECTS: tuple[PickingObject, ...] = (
    PickingObject(
        "box",
        (_Part("box", (0.036, 0.07, 0.05), (0, 0, 0.025)),),
        mass=0.1,
        com=(0, 0, 0.025),
        grasp_xy=(0, 0),
        grasp_z=0.03,
        grasp_yaw=0,
        grip_width=0.036,
    ),
    PickingObject(
        "cylinder",
        (_Part("cylinder", (0.02, 0.07), (0, 0, 0.035)),),
        mass=0.1,
        com=(0, 0, 0.035),
        grasp_xy=(0, 0),
        grasp_z=0.04,
        grasp_yaw=0,
        grip_width=0.04,
    ),
    PickingObject(
        "capsule",
        (_Part("capsule", (0.018, 0.05), (0, 0, 0.018), _LYING),),
        mass=0.1,
        com=(0, 0, 0.018),
        grasp_xy=(0, 0),
        grasp_z=0.018,
        grasp_yaw=0,
        grip_width=0.036,
    ),
    PickingObject(
        "sphere",
        (_Part("sphere", (0.024,), (0, 0, 0.024)),),
        mass=0.1,
        com=(0, 0, 0.024),
        grasp_xy=(0, 0),
        grasp_z=0.024,
        grasp_yaw=0,
        grip_width=0.048,
    ),
    PickingObject(
        "L",
        (
            _Part("box", (0.03, 0.08, 0.04), (0, 0, 0.02)),
            _Part("box", (0.04, 0.03, 0.04), (0.035, 0.025, 0.02)),
        ),
        mass=0.1,
        com=(0.01, 0.005, 0.02),
        grasp_xy=(0.0, -0.005),
        grasp_z=0.025,
        grasp_yaw=0,
        grip_width=0.03,
    ),
    PickingObject(
        "T",
        (
            _Part("box", (0.03, 0.09, 0.04), (0, 0, 0.02)),
            _Part("box", (0.05, 0.024, 0.04), (0.04, 0, 0.02)),
        ),
        mass=0.1,
        com=(0.012, 0, 0.02),
        grasp_xy=(0.045, 0.0),
        grasp_z=0.025,
        grasp_yaw=math.pi / 2,
        grip_width=0.024,
    ),
    PickingObject(
        "dumbbell",
        (
            _Part("cylinder", (0.012, 0.06), (0, 0, 0.022), _LYING),
            _Part("sphere", (0.022,), (0, 0.045, 0.022)),
            _Part("sphere", (0.022,), (0, -0.045, 0.022)),
        ),
        mass=0.1,
        com=(0, 0, 0.022),
        grasp_xy=(0.0, 0.0),
        grasp_z=0.022,
        grasp_yaw=0,
        grip_width=0.024,
    ),
)

_PICKING_COLOURS = (
    (0.85, 0.3, 0.25, 1.0),
    (0.3, 0.7, 0.35, 1.0),
    (0.95, 0.75, 0.2, 1.0),
    (0.6, 0.35, 0.75, 1.0),
    (0.25, 0.6, 0.8, 1.0),
    (0.9, 0.5, 0.15, 1.0),
    (0.5, 0.5, 0.55, 1.0),
)


def load_picking_object(client: int, index: int) -> int:
    """Load ``PICKING_OBJECTS[index]`` at the origin; return its body id."""
    if not 0 <= index < len(PICKING_OBJECTS):
        raise ValueError(f"picking object index {index} out of range; expected 0..{len(PICKING_OBJECTS) - 1}")
    obj = PICKING_OBJECTS[index]
    urdf = _compound_urdf(obj.name, list(obj.parts), obj.mass, obj.com, 3e-5, _PICKING_COLOURS[index])
    return p.loadURDF(_cached_file(urdf, ".urdf"), physicsClientId=client)
