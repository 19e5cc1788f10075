"""The Franka Panda arm of ``pybullet_data`` with its parallel gripper, driven in end-effector (TCP) space.

Tool centre point (TCP): the ``panda_grasptarget`` link, between the finger pads. The gripper always points down;
its yaw ``theta`` is the angle of the hand's x axis from world +x, and the fingers close along
``(-sin theta, cos theta)`` (world +y at ``theta = 0``). The gripper is symmetric under a half turn, so yaws are
equivalent modulo pi.

Control: the target pose is solved with pybullet's damped IK (null space pulled toward a rest posture) and the
seven arm joints follow it with position motors, their targets ramped over the physics sub-steps of one action along
the straight Cartesian line (each sub-step's targets solved exactly: the same TCP path in every arm posture). The
fingers are force-limited position motors; grasps hold by contact friction (no grasp constraint).
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
from collections.abc import Callable
from xml.etree import ElementTree

import numpy as np
import pybullet as pb
import pybullet_data

from sb3_symvd.common.atomic import atomic_path

ARM_JOINTS = tuple(range(7))
FINGER_JOINTS = (9, 10)
TCP_LINK = 11
BASE_POSITION = (-0.05, 0.0, 0.0)
#: Largest distance between the finger pads (metres).
MAX_OPENING = 0.08
_REST = (0.0, -0.3, 0.0, -2.2, 0.0, 2.0, math.pi / 4)
_DOWN_ROLL = math.pi
#: Damping and iterations of the final IK solve: near-undamped steps land within ~1e-8 m of the target from the
#: null-space solution (centimetres off) anywhere in the workspace.
_NEWTON_DAMPING = 1e-4
_NEWTON_ITERATIONS = 6


class PandaRobot:
    """A fixed-base Panda in ``client``, its base at ``BASE_POSITION`` (5 cm behind the origin, which keeps the IK
    exact closer to the near edge of the workspace).

    :param client: pybullet physics client id.
    :param kinematic_client: a client for the IK copy of the arm (it holds no geometry).
    :param finger_force: force limit of each finger motor (N).
    :param arm_force: force limit of each arm motor (N m): a stiff position-controlled arm, so that the TCP lands
        on its target within ~1 mm whatever the arm's configuration (which C4-rotated scenes rely on).
    """

    def __init__(self, client: int, kinematic_client: int, finger_force: float = 40.0, arm_force: float = 1000.0):
        self.client = client
        self.finger_force = finger_force
        self.arm_force = arm_force
        path = os.path.join(pybullet_data.getDataPath(), "franka_panda", "panda.urdf")
        self.body = pb.loadURDF(
            path, BASE_POSITION, useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=client
        )
        # IK runs on a geometry-free copy of the arm (no visual or collision shapes: invisible to any camera, ~no
        # memory) in another client, e.g. the heightmap's render-only client.
        self._kin_client = kinematic_client
        self._kin_body = pb.loadURDF(
            _kinematic_urdf(path), BASE_POSITION, useFixedBase=True, physicsClientId=self._kin_client
        )
        infos = [pb.getJointInfo(self.body, j, physicsClientId=client) for j in ARM_JOINTS]
        self._lower = [i[8] for i in infos] + [0.0, 0.0]
        self._upper = [i[9] for i in infos] + [0.04, 0.04]
        self._ranges = [u - lo for u, lo in zip(self._upper, self._lower)]
        self._rest = list(_REST) + [0.04, 0.04]
        for finger in FINGER_JOINTS:
            pb.changeDynamics(
                self.body,
                finger,
                lateralFriction=1.5,
                spinningFriction=0.01,
                frictionAnchor=True,
                physicsClientId=client,
            )
        # The real Panda's fingers are coupled (URDF mimic joint): a gear constraint keeps them symmetric, so that a
        # held object cannot slide side to side with both fingers (otherwise a zero-stiffness mode of two motors).
        gear = pb.createConstraint(
            self.body,
            FINGER_JOINTS[0],
            self.body,
            FINGER_JOINTS[1],
            pb.JOINT_GEAR,
            [1, 0, 0],
            [0, 0, 0],
            [0, 0, 0],
            physicsClientId=client,
        )
        pb.changeConstraint(gear, gearRatio=-1, erp=0.1, maxForce=100, physicsClientId=client)
        self._arm_targets = np.array(_REST)
        self._opening_target = MAX_OPENING

    # ------------------------------------------------------------------------------------------- kinematics
    def inverse_kinematics(self, position: np.ndarray, yaw: float, seed: np.ndarray | None = None) -> np.ndarray:
        """Arm joint positions ``(7,)`` that put the TCP at ``position`` pointing down with ``yaw``.

        Solved on a private kinematic copy of the arm: a null-space solve toward the rest posture (within joint
        limits) seeded at ``seed`` (default: the current arm state; it alone leaves errors of up to ~1 cm), then
        :meth:`solve_near` from that solution."""
        self._set_kinematic(self.arm_positions() if seed is None else seed)
        q = pb.calculateInverseKinematics(
            self._kin_body,
            TCP_LINK,
            list(position),
            pb.getQuaternionFromEuler([_DOWN_ROLL, 0.0, yaw]),
            lowerLimits=self._lower,
            upperLimits=self._upper,
            jointRanges=self._ranges,
            restPoses=self._rest,
            maxNumIterations=30,
            residualThreshold=1e-5,
            physicsClientId=self._kin_client,
        )
        return self.solve_near(np.asarray(q[:7]), position, yaw, iterations=_NEWTON_ITERATIONS)

    def solve_near(self, seed: np.ndarray, position: np.ndarray, yaw: float, iterations: int = 2) -> np.ndarray:
        """Arm joint positions ``(7,)`` near ``seed`` that put the TCP at ``position`` pointing down with ``yaw``:
        near-undamped Gauss-Newton steps from ``seed``. From a seed a few millimetres off, 2 steps land within ~1e-8
        m and 1 step within ~1e-6 m (pybullet's default damping gains only ~10 % per iteration: 0.1 mm left after
        100)."""
        self._set_kinematic(seed)
        q = pb.calculateInverseKinematics(
            self._kin_body,
            TCP_LINK,
            list(position),
            pb.getQuaternionFromEuler([_DOWN_ROLL, 0.0, yaw]),
            jointDamping=[_NEWTON_DAMPING] * 9,
            maxNumIterations=iterations,
            residualThreshold=1e-10,
            physicsClientId=self._kin_client,
        )
        return np.asarray(q[:7])

    def _set_kinematic(self, q: np.ndarray) -> None:
        pb.resetJointStatesMultiDof(
            self._kin_body, ARM_JOINTS, [[value] for value in q], physicsClientId=self._kin_client
        )

    def target_tcp_pose(self) -> tuple[np.ndarray, float]:
        """The TCP position ``(3,)`` and yaw where the arm's current joint targets put it (forward kinematics)."""
        self._set_kinematic(self._arm_targets)
        state = pb.getLinkState(
            self._kin_body, TCP_LINK, computeForwardKinematics=True, physicsClientId=self._kin_client
        )
        return _position_and_yaw(state)

    def tcp_pose(self) -> tuple[np.ndarray, float]:
        """The measured TCP position ``(3,)`` and yaw (radians, in ``(-pi, pi]``)."""
        state = pb.getLinkState(self.body, TCP_LINK, computeForwardKinematics=True, physicsClientId=self.client)
        return _position_and_yaw(state)

    def opening(self) -> float:
        """Measured distance between the finger pads (metres)."""
        states = pb.getJointStates(self.body, FINGER_JOINTS, physicsClientId=self.client)
        return float(states[0][0] + states[1][0])

    @property
    def opening_target(self) -> float:
        """The commanded distance between the finger pads (metres)."""
        return self._opening_target

    def arm_positions(self) -> np.ndarray:
        return np.array([s[0] for s in pb.getJointStates(self.body, ARM_JOINTS, physicsClientId=self.client)])

    # ---------------------------------------------------------------------------------------------- control
    def teleport(self, position: np.ndarray, yaw: float, opening: float) -> None:
        """Put the gripper at a pose instantly (resets; zero arm and finger velocities), solving IK from the rest
        posture."""
        q = self.inverse_kinematics(position, yaw, seed=np.array(_REST))
        for _ in range(2):  # refine from the previous solution: precise and independent of the history
            q = self.inverse_kinematics(position, yaw, seed=q)
        for joint, value in zip(ARM_JOINTS, q):
            pb.resetJointState(self.body, joint, value, physicsClientId=self.client)
        for finger in FINGER_JOINTS:
            pb.resetJointState(self.body, finger, opening / 2, physicsClientId=self.client)
        self._arm_targets = q
        self.set_gripper(opening)
        self._drive_arm(q)

    def set_gripper(self, opening: float) -> None:
        """Command the distance between the finger pads (clipped to ``[0, MAX_OPENING]``)."""
        self._opening_target = float(np.clip(opening, 0.0, MAX_OPENING))
        pb.setJointMotorControlArray(
            self.body,
            FINGER_JOINTS,
            pb.POSITION_CONTROL,
            targetPositions=[self._opening_target / 2] * 2,
            forces=[self.finger_force] * 2,
            physicsClientId=self.client,
        )

    def plan_arm(self, position: np.ndarray, yaw: float) -> tuple[np.ndarray, Callable[[float], np.ndarray]]:
        """A move of the TCP to ``position``/``yaw``: the arm's current joint targets ``(7,)`` and the joint targets
        ``path(s)`` ``(7,)`` at the fraction ``s`` in [0, 1] of the way, on the straight line from where the current
        targets put the TCP, its yaw turned in proportion (by less than half a turn).

        Every point is solved exactly (:meth:`solve_near`, seeded on the joint-space line between the end points):
        a joint-space line alone bows off the straight path by up to ~1 cm, differently in every arm posture, so
        a scene and its quarter turn (another posture) would be swept differently."""
        start, goal = self._arm_targets.copy(), self.inverse_kinematics(position, yaw)
        start_position, start_yaw = self.target_tcp_pose()
        move = np.asarray(position, dtype=np.float64) - start_position
        turn = math.remainder(yaw - start_yaw, 2 * math.pi)
        last = [0.0, start]  # the previous point (s, joints): seeded from it, one step lands within ~1e-6 m

        def path(s: float) -> np.ndarray:
            seed = last[1] + (goal - start) * (s - last[0])
            last[:] = s, self.solve_near(seed, start_position + move * s, start_yaw + turn * s, iterations=1)
            return last[1]

        return start, path

    @property
    def arm_targets(self) -> np.ndarray:
        """The arm motors' current joint targets ``(7,)``."""
        return self._arm_targets.copy()

    def drive_arm(self, joint_targets: np.ndarray) -> None:
        """Set the arm motors' targets (used per physics sub-step while ramping)."""
        self._arm_targets = np.asarray(joint_targets, dtype=np.float64)
        self._drive_arm(self._arm_targets)

    def _drive_arm(self, q: np.ndarray) -> None:
        pb.setJointMotorControlArray(
            self.body,
            ARM_JOINTS,
            pb.POSITION_CONTROL,
            targetPositions=list(q),
            forces=[self.arm_force] * 7,
            positionGains=[0.6] * 7,
            physicsClientId=self.client,
        )

    # -------------------------------------------------------------------------------------------- contacts
    def finger_contacts(self, body: int) -> tuple[list, list]:
        """Contact points of the left and right finger with ``body``."""
        left, right = (
            pb.getContactPoints(bodyA=self.body, bodyB=body, linkIndexA=finger, physicsClientId=self.client)
            for finger in FINGER_JOINTS
        )
        return list(left), list(right)

    def contact_forces(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The contacts of other bodies with the arm and hand: their points on the robot ``(n, 3)``, and the normal
        and the friction forces they exert on it ``(n, 3)`` each (N); ``None`` without contacts."""
        points = pb.getContactPoints(bodyA=self.body, physicsClientId=self.client)
        if not points:
            return None
        positions = np.array([point[5] for point in points]).reshape(-1, 3)
        # the contact normal on B points from B toward A, the robot
        normal = np.array([point[9] * np.asarray(point[7]) for point in points]).reshape(-1, 3)
        friction = np.array(
            [point[10] * np.asarray(point[11]) + point[12] * np.asarray(point[13]) for point in points]
        ).reshape(-1, 3)
        return positions, normal, friction

    def is_holding(self, body: int, max_normal_z: float = 0.3) -> bool:
        """``body`` is gripped: each finger pad pushes on it with a nearly horizontal contact normal (BulletArm's
        ``|n_z| < 0.3``), the two from opposite sides, so the object lies between the pads."""
        left, right = self.finger_contacts(body)
        left_normals = [np.asarray(pt[7]) for pt in left if abs(pt[7][2]) < max_normal_z]
        right_normals = [np.asarray(pt[7]) for pt in right if abs(pt[7][2]) < max_normal_z]
        return any(float(a @ b) < 0.0 for a in left_normals for b in right_normals)


def _position_and_yaw(link_state) -> tuple[np.ndarray, float]:
    """A ``getLinkState`` world position ``(3,)`` and the yaw of the link's x axis."""
    x_axis = np.asarray(pb.getMatrixFromQuaternion(link_state[5])).reshape(3, 3)[:, 0]
    return np.asarray(link_state[4]), math.atan2(x_axis[1], x_axis[0])


def _kinematic_urdf(path: str) -> str:
    """The URDF at ``path`` without visual and collision elements (links, inertias and joints only), cached in the
    temporary directory."""
    folder = os.path.join(tempfile.gettempdir(), "sb3_symvd_assets")
    os.makedirs(folder, exist_ok=True)
    with open(path, "rb") as file:
        source = file.read()
    target = os.path.join(folder, f"kinematic_{hashlib.sha1(source).hexdigest()[:12]}.urdf")
    if not os.path.exists(target):
        root = ElementTree.fromstring(source)
        for link in root.iter("link"):
            for child in [c for c in link if c.tag in ("visual", "collision")]:
                link.remove(child)
        with atomic_path(target) as partial:  # concurrent workers never read a half-written file
            ElementTree.ElementTree(root).write(partial)
    return target
