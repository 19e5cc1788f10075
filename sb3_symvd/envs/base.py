"""The common core of the seven closed-loop manipulation tasks: :class:`ManipulationEnv`.

Scene and robot
    A Franka Panda (``pybullet_data``; base 5 cm behind the world origin) over a floor at z = 0, driven in
    end-effector space (see :mod:`sb3_symvd.envs.robot`; objects move only through finger contacts, no grasp
    constraint). Workspace ``WORKSPACE = [[0.3, 0.6], [-0.15, 0.15], [0.01, 0.25]]`` (x, y, z in metres,
    BulletArm's closed-loop workspace; the TCP is clipped to it); its centre ``WORKSPACE_CENTRE = (0.45, 0)`` is the
    centre of every C4 rotation. Each episode starts with the gripper at the centre, z 0.2, yaw 0, open. Physics at
    240 Hz, ``n_substeps`` (24) sub-steps per action; the TCP's target moves along the straight line to the action's
    target with a smoothstep profile over the first 21 (the arm's joint targets solved exactly at every sub-step, so
    the gripper sweeps the same path in every arm posture: a scene and its quarter turn see the same contacts).
    A contact reflex (like the real Panda's) stops the arm for the rest of the action, back where the
    strain began, once contacts press the hand up by more than ``PRESS_LIMIT`` while it moves down, or resist its
    motion by more than ``PUSH_LIMIT`` for ``PUSH_SUBSTEPS`` physics steps: without it the stiff arm drives fingers
    and objects centimetres into each other and the floor.

Action ``Box(-1, 1, (5,))`` = ``[p, dx, dy, dz, dtheta]`` (the env's ``action_layout``, by default
``sb3_symvd.symmetry.BULLETARM_LAYOUT``)
    ``p`` -> gripper opening ``(p + 1) / 2`` of its 8 cm stroke; ``dx, dy, dz`` -> +-0.05 m world-frame moves of the
    TCP from its measured position; ``dtheta`` -> +-``dtheta_scale`` (pi/4 default, the paper's and BulletArm's
    45 degrees; pi/8 an option) of yaw. NaN/inf or wrongly shaped actions raise ``ValueError``; finite ones are
    clipped to the box.

Yaw (exact under quarter turns)
    The gripper is symmetric under a half turn, so its state is its yaw modulo pi; the commanded yaw is never
    clipped, and every turn by ``dtheta`` is executed as such. The hand's physical yaw stays in ``YAW_RANGE``
    (where the IK is exact): before a turn that would leave it, the arm is re-seated with the hand half a turn
    around (same TCP, same finger opening: the same gripper geometry). Resets and scene rotations set the yaw modulo
    pi, so a quarter-turned scene driven by ``R_g(a)`` reproduces the episode, except for the arm's own posture
    above the gripper (its base does not turn).

Observation ``Box(0, 1, (2, obs_size, obs_size), float32)``
    Channel 0: an orthographic top-down heightmap centred on the gripper, metric heights in metres above the
    floor (0 = floor), image side ``1.5 x 0.3 m`` = 0.45 m (BulletArm's), rows along world +x and columns along
    world +y (so
    ``torch.rot90(obs, 1, dims=(-2, -1))`` is a +90 degree turn of the scene, matching ``symmetry.C4``). The gripper
    is painted in as its two finger footprints at the TCP's height (the pads' centre, 1.1 cm above the finger tips,
    so that it stays visible at the lowest TCP height of 0.01 m); the arm is not drawn. Channel 1: the
    holding bit (:meth:`is_holding`: an object is gripped between the two finger pads) as a constant plane.

Reward, episode end, info
    Sparse reward 1 on success, ``terminated`` on success or when the episode is invalid (as in BulletArm: an
    object not held left the workspace square; or NaN, or the arm diverged: ``info["invalid_sim"] = True``);
    ``truncated`` at the step limit. ``info["is_success"]`` follows the SB3 / rl-zoo3 convention.
    Step limit: the registered ids carry ``max_episode_steps=50`` (gymnasium's ``TimeLimit``; pass
    ``gym.make(id, max_episode_steps=100)`` to change it). The env kwarg ``max_steps`` sets an internal limit as
    well; left ``None`` it is 50 when the class is built directly and off under ``gym.make`` (the TimeLimit rules).

Kwargs (every task)
    ``obs_size`` (128; even), ``max_steps`` (see above), ``dtheta_scale`` (pi/4), ``init_sector=(lo, hi)``
    (radians: keep only initial scenes whose ``scene_angle()`` - by default the polar angle of the first object
    about the workspace centre - lies in ``[lo, hi)`` modulo 2 pi, e.g. ``(0, pi/2)`` for one quadrant),
    ``init_rotation=k`` (rotate every initial scene, gripper included, by k quarter turns about the centre: with
    ``init_sector`` this is the paper's evaluation on unseen symmetric transformations), ``render_mode``
    (``"rgb_array"``: :meth:`render` returns the front view; ``"human"`` is gymnasium's ``HumanRendering`` of it,
    applied by ``gym.make``), ``n_substeps`` (24), ``obs_dtype`` (``"float32"``, the ``[0, 1]`` float
    observation; ``"uint8"``: the same rounded to ``Box(0, 255, ..., uint8)``, a 0.0039 m height step, the image
    space stock SB3 policies such as ``SAC("CnnPolicy", env)`` take).

Teacher-side methods (call them through ``vec_env.env_method``)
    :meth:`planner_action` (scripted expert on privileged state, reactive: valid from any state),
    :meth:`render_front_view` (224x224x3 uint8 RGB, rendered only when called), ``instruction``, ``task_name``.

Symmetry hooks (for tests and experiments)
    :meth:`rotate_scene` turns the current physical state by k quarter turns about the workspace centre;
    :meth:`scene_state` returns the state as arrays and :func:`rotate_state` the same arrays rotated, so
    ``env.rotate_scene(k); env.scene_state() ~= rotate_state(old_state, k)`` and stepping with ``R_g(a)`` from the
    rotated scene can be compared with the rotated next state.

Writing a task (subclass API)
    Class attributes ``task_name`` and ``instruction``. Override:

    * ``_build_scene()`` - once, in ``__init__``: create the task's bodies with :meth:`add_block` /
      :meth:`add_body` (physics body + its heightmap twin) and visual-only markers (goal pads) with :meth:`add_marker`.
    * ``_reset_scene(rng)`` - every reset: place the bodies (``place_body``, ``sample_positions``) using only
      ``rng`` (a ``np.random.Generator``) so that the scene is seeded; the distribution must be invariant under
      quarter turns about ``WORKSPACE_CENTRE`` (sample in a centred square and uniform yaws).
    * ``_is_success() -> bool`` and ``_planner_action() -> np.ndarray (5,)`` (build it from :meth:`move_action`,
      :meth:`reached`, :meth:`sweep_action`; it must be a function of the current state only).
    * optionally ``_task_points() -> dict[str, np.ndarray]`` (task-specific world points such as a goal, shape
      ``(..., 3)``; they are part of ``scene_state`` and rotate with the scene), ``_rotate_task_state(k)`` (rotate
      those points in place), ``scene_angle()``, ``_sim_valid()``.

    Bodies made with ``add_block``/``add_body`` are "objects": they rotate with the scene, are checked for leaving
    the workspace (unless fixed to the floor, like the drawer's cabinet), count for the holding bit and are drawn
    in the heightmap. All bodies are created once; each reset
    restores the pybullet state saved after ``_build_scene`` (deterministic, no reloads) before ``_reset_scene``.
    A body not used in an episode can be put aside with :meth:`park` (hidden, ignored until the next reset).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import pybullet as pb
import pybullet_data
from gymnasium import spaces

from sb3_symvd.envs import DEFAULT_MAX_EPISODE_STEPS
from sb3_symvd.envs.camera import HeightmapCamera, front_view, paint_gripper
from sb3_symvd.envs.robot import MAX_OPENING, PandaRobot
from sb3_symvd.symmetry import BULLETARM_LAYOUT, ActionLayout

#: x, y, z bounds of the TCP (metres): BulletArm's closed-loop workspace, 0.3 m square.
WORKSPACE = np.array([[0.3, 0.6], [-0.15, 0.15], [0.01, 0.25]])
#: Centre of the workspace in the plane: the centre of every scene rotation.
WORKSPACE_CENTRE = WORKSPACE[:2].mean(axis=1)
START_Z = 0.2
#: Largest translation per action (metres).
STEP_SIZE = 0.05
#: ``obs_dtype`` -> the upper bound of the observation space (the observation is ``[0, 1]`` times it).
OBS_DTYPES: dict[str, int] = {"float32": 1, "uint8": 255}

#: Side of the heightmap over the workspace width (BulletArm's ``view_scale``: 0.45 m for the 0.3 m workspace).
VIEW_SCALE = 1.5
#: Range of the hand's physical yaw (radians) in which the Panda's IK is exact everywhere in the workspace (near
#: the workspace's near corners, at the floor, it is no wider). It is wider than pi + pi/4, so that any turn from
#: inside it ends inside it, or inside it after the re-seat of the hand half a turn around (see ``step``).
YAW_RANGE = (-5 * math.pi / 8, 5 * math.pi / 8)
#: A contact force reflex (like the real Panda's): an action's arm motion stops once the net contact force on the
#: arm and hand pushes up with more than ``PRESS_LIMIT`` while it moves down, or against its planar motion with more
#: than ``PUSH_LIMIT`` (newtons), instead of the stiff arm driving fingers and objects into each other and the
#: floor. (A push may take more force than a press: a finger meeting a 0.5 kg block at speed takes ~150 N.)
PRESS_LIMIT = 15.0
PUSH_LIMIT = 50.0
#: A push stops the arm only after this many physics steps in a row (the one-step force spike of a finger meeting a
#: block at speed is no reason to stop; a press stops it at once).
PUSH_SUBSTEPS = 3
#: Constraint solver iterations per physics step.
SOLVER_ITERATIONS = 100
_PARK_X = 5.0


def rotate_points(points: np.ndarray, quarter_turns: int) -> np.ndarray:
    """Rotate world points ``(..., 2)`` or ``(..., 3)`` by ``quarter_turns * 90`` degrees about the workspace centre
    (counter-clockwise seen from +z); z is unchanged."""
    points = np.array(points, dtype=np.float64)
    angle = quarter_turns * math.pi / 2
    c, s = round(math.cos(angle)), round(math.sin(angle))
    rel = points[..., :2] - WORKSPACE_CENTRE
    points[..., 0] = WORKSPACE_CENTRE[0] + c * rel[..., 0] - s * rel[..., 1]
    points[..., 1] = WORKSPACE_CENTRE[1] + s * rel[..., 0] + c * rel[..., 1]
    return points


def wrap_angle(angle: float, period: float = 2 * math.pi) -> float:
    """``angle`` wrapped into ``[-period/2, period/2)``."""
    return (angle + period / 2) % period - period / 2


def _quat_multiply(a, b) -> tuple[float, ...]:
    return pb.multiplyTransforms([0, 0, 0], a, [0, 0, 0], b)[1]


def rotate_state(state: dict[str, np.ndarray], quarter_turns: int) -> dict[str, np.ndarray]:
    """The :meth:`ManipulationEnv.scene_state` arrays of the scene turned by ``quarter_turns`` about the centre."""
    out = {key: np.array(value, dtype=np.float64) for key, value in state.items()}
    turn = pb.getQuaternionFromEuler([0, 0, quarter_turns * math.pi / 2])
    out["gripper_pos"] = rotate_points(state["gripper_pos"], quarter_turns)
    out["gripper_yaw"] = np.array(wrap_angle(float(state["gripper_yaw"]) + quarter_turns * math.pi / 2, math.pi))
    if len(state["object_pos"]):
        out["object_pos"] = rotate_points(state["object_pos"], quarter_turns)
        out["object_orn"] = np.array([_quat_multiply(turn, q) for q in state["object_orn"]])
    for key in state:
        if key.startswith("task_"):
            out[key] = rotate_points(state[key], quarter_turns)
    return out


def _strain(
    points: np.ndarray, normal: np.ndarray, friction: np.ndarray, tcp: np.ndarray, move: np.ndarray, turn: float
) -> tuple[bool, bool]:
    """How the contact forces on the robot (``normal`` and ``friction`` forces ``(n, 3)`` at ``points`` ``(n, 3)``)
    oppose the action's motion (the TCP ``move`` ``(3,)`` and the ``turn`` about +z through ``tcp``): ``pressed``,
    the hand is pushed up by contact normals while it moves down; ``pushed``, the contacts resist the commanded
    motion of their points. Moving away from a contact is neither."""
    pressed = move[2] < -1e-3 and normal[:, 2].sum() > PRESS_LIMIT
    forces = normal + friction
    lever = points - tcp
    motion = move + turn * np.stack([-lever[:, 1], lever[:, 0], np.zeros(len(points))], axis=-1)
    length = np.linalg.norm(motion, axis=-1)
    moving = length > 1e-4
    resisting = -float(np.sum(np.einsum("ij,ij->i", forces[moving], motion[moving]) / length[moving]))
    return bool(pressed), resisting > PUSH_LIMIT


def _is_fixed(client: int, body: int) -> bool:
    """Whether a body's base is fixed to the world (pybullet gives a fixed base zero mass)."""
    return pb.getDynamicsInfo(body, -1, physicsClientId=client)[0] == 0.0


class ManipulationEnv(gym.Env):
    """Base class of the closed-loop pybullet tasks (see the module docstring for the full contract)."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 5}
    task_name: ClassVar[str] = ""
    instruction: ClassVar[str] = ""
    workspace: ClassVar[np.ndarray] = WORKSPACE
    workspace_centre: ClassVar[np.ndarray] = WORKSPACE_CENTRE
    #: Which action component is which (the indices are read from here, never hard-coded).
    action_layout: ClassVar[ActionLayout] = BULLETARM_LAYOUT
    #: Sampling defaults (BulletArm's): object centres this far apart and from the workspace edge.
    min_object_distance: ClassVar[float] = 0.12
    edge_padding: ClassVar[float] = 0.06

    def __init__(
        self,
        obs_size: int = 128,
        max_steps: int | None = None,
        dtheta_scale: float = math.pi / 4,
        init_sector: tuple[float, float] | None = None,
        init_rotation: int = 0,
        render_mode: str | None = None,
        n_substeps: int = 24,
        obs_dtype: str = "float32",
    ):
        if obs_dtype not in OBS_DTYPES:
            raise ValueError(f"obs_dtype must be one of {tuple(OBS_DTYPES)}, got {obs_dtype!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        if init_sector is not None:
            lo, hi = (float(v) for v in init_sector)
            if not hi > lo:
                raise ValueError(f"init_sector=(lo, hi) needs hi > lo (radians), got {init_sector}")
        if int(init_rotation) != init_rotation:
            raise ValueError(f"init_rotation is a number of quarter turns (an integer), got {init_rotation}")
        if n_substeps < 4:
            raise ValueError(f"n_substeps must be >= 4, got {n_substeps}")
        if max_steps is not None and max_steps < 1:
            raise ValueError(f"max_steps must be a positive integer or None, got {max_steps}")
        self.obs_size = int(obs_size)
        self.dtheta_scale = float(dtheta_scale)
        self.init_sector = init_sector
        self.init_rotation = int(init_rotation) % 4
        self.render_mode = render_mode
        self.n_substeps = int(n_substeps)
        self._max_steps_kwarg = max_steps

        names = self.action_layout.names
        self._gripper_index, self._z_index = names.index("p"), names.index("dz")
        self._move_indices = [*self.action_layout.planar, self._z_index]
        self._yaw_index = self.action_layout.yaw
        self.camera = HeightmapCamera(self.obs_size, VIEW_SCALE * (WORKSPACE[0, 1] - WORKSPACE[0, 0]))
        self.obs_dtype = obs_dtype
        high = OBS_DTYPES[obs_dtype]
        self.observation_space = spaces.Box(0, high, (2, self.obs_size, self.obs_size), np.dtype(obs_dtype))
        self.action_space = spaces.Box(-1.0, 1.0, (self.action_layout.dim,), np.float32)

        self.client = pb.connect(pb.DIRECT)
        pb.setGravity(0, 0, -9.81, physicsClientId=self.client)
        pb.setTimeStep(1.0 / 240.0, physicsClientId=self.client)
        # up to twice pybullet's 50 solver iterations (with 50 a finger pushing a cube at speed sinks up to 7 mm into
        # it), stopping early once converged (a quarter faster than always running them)
        pb.setPhysicsEngineParameter(
            numSolverIterations=SOLVER_ITERATIONS, solverResidualThreshold=1e-5, physicsClientId=self.client
        )
        pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.client)
        self.floor = pb.loadURDF("plane.urdf", physicsClientId=self.client)
        self.robot = PandaRobot(self.client, kinematic_client=self.camera.client)
        self.objects: list[int] = []
        self._active: list[int] = []
        self._markers: list[tuple[int, int]] = []
        self._build_scene()
        #: Objects that can move (a fixed base, like the drawer's cabinet, cannot leave the workspace).
        self._movable = [body for body in self.objects if not _is_fixed(self.client, body)]
        self._snapshot = pb.saveState(physicsClientId=self.client)
        self._yaw = 0.0
        self._steps = 0
        self._needs_reset = True

    # ================================================================================== task hooks (override)
    def _build_scene(self) -> None:
        """Create the task's bodies (once)."""
        raise NotImplementedError

    def _reset_scene(self, rng: np.random.Generator) -> None:
        """Place the task's bodies for a new episode, drawing only from ``rng``."""
        raise NotImplementedError

    def _is_success(self) -> bool:
        raise NotImplementedError

    def _planner_action(self) -> np.ndarray:
        raise NotImplementedError

    def _task_points(self) -> dict[str, np.ndarray]:
        """Task-specific world points ``(..., 3)`` that rotate with the scene (e.g. a goal)."""
        return {}

    def _rotate_task_state(self, quarter_turns: int) -> None:
        """Rotate the task-specific state returned by :meth:`_task_points` (and anything derived from it)."""

    def _sim_valid(self) -> bool:
        """Task-specific validity checks on top of the generic ones."""
        return True

    def scene_angle(self) -> float:
        """The orientation of the scene about the workspace centre used by ``init_sector`` (radians)."""
        x, y = self.body_position(self._active[0])[:2] - WORKSPACE_CENTRE
        return math.atan2(y, x)

    # ======================================================================================= scene helpers
    def add_body(self, create: Callable[[int], int]) -> int:
        """Create an object with ``create(client) -> body id`` in the physics client and, as its heightmap twin, in
        the render client (``create`` is called once for each; it may load a URDF or build a multibody). Returns
        the physics body id."""
        body = create(self.client)
        self.camera.add_twin(create, self.client, body)
        self.objects.append(body)
        self._active.append(body)
        return body

    def add_block(
        self,
        half_extents=(0.025, 0.025, 0.025),
        mass: float = 0.1,
        color=(0.9, 0.3, 0.2, 1.0),
        friction: float = 1.0,
    ) -> int:
        """A box object (default: the 5 cm cube of 0.1 kg with friction 1 of the reference)."""

        def create(client: int) -> int:
            visual = pb.createVisualShape(
                pb.GEOM_BOX, halfExtents=half_extents, rgbaColor=color, physicsClientId=client
            )
            collision = -1
            if client == self.client:
                collision = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half_extents, physicsClientId=client)
            body = pb.createMultiBody(mass, collision, visual, [_PARK_X, 0, 1], physicsClientId=client)
            if client == self.client:
                pb.changeDynamics(body, -1, lateralFriction=friction, physicsClientId=client)
            return body

        return self.add_body(create)

    def add_marker(self, create: Callable[[int], int]) -> int:
        """A visual-only body (no collision shape, no physics), e.g. a goal pad: drawn in the heightmap and in the
        front view, but not an object. ``create(client)`` must build it without a collision shape. Place it with
        :meth:`set_marker_pose`. Returns a marker handle."""
        self._markers.append((create(self.client), self.camera.add_twin(create)))
        return len(self._markers) - 1

    def set_marker_pose(self, marker: int, position, orientation=(0.0, 0.0, 0.0, 1.0)) -> None:
        body, twin = self._markers[marker]
        pb.resetBasePositionAndOrientation(body, list(position), orientation, physicsClientId=self.client)
        self.camera.set_pose(twin, position, orientation)

    def place_body(self, body: int, position, yaw: float = 0.0) -> None:
        """Put a body at rest at ``position`` (3,) with ``yaw`` about +z."""
        orientation = pb.getQuaternionFromEuler([0.0, 0.0, yaw])
        pb.resetBasePositionAndOrientation(body, list(position), orientation, physicsClientId=self.client)
        pb.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)

    def park(self, body: int) -> None:
        """Remove an object from this episode: moved far away, hidden, ignored by checks until the next reset."""
        self.place_body(body, [_PARK_X + 0.5 * self.objects.index(body), 0.0, 0.5])
        if body in self._active:
            self._active.remove(body)

    @property
    def active_objects(self) -> list[int]:
        """The objects in play this episode (all objects except parked ones)."""
        return list(self._active)

    def sample_positions(
        self,
        rng: np.random.Generator,
        n: int,
        min_distance: float | None = None,
        padding: float | None = None,
        max_tries: int = 10_000,
    ) -> np.ndarray:
        """``n`` planar positions ``(n, 2)`` uniform in the workspace square shrunk by ``padding``, pairwise at least
        ``min_distance`` apart (rejection sampling; a C4-invariant distribution)."""
        min_distance = self.min_object_distance if min_distance is None else min_distance
        padding = self.edge_padding if padding is None else padding
        lo, hi = WORKSPACE[:2, 0] + padding, WORKSPACE[:2, 1] - padding
        for _ in range(max_tries):
            points = rng.uniform(lo, hi, size=(n, 2))
            gaps = np.linalg.norm(points[:, None] - points[None], axis=-1) + np.eye(n) * 1e9
            if gaps.min() >= min_distance:
                return points
        raise RuntimeError(f"could not place {n} objects {min_distance} m apart with padding {padding} m")

    def in_sampling_square(self, xy, padding: float | None = None) -> bool:
        """Whether planar points ``(..., 2)`` lie in the workspace square shrunk by ``padding`` (``edge_padding``)."""
        padding = self.edge_padding if padding is None else padding
        xy = np.asarray(xy)
        return bool(np.all((xy >= WORKSPACE[:2, 0] + padding) & (xy <= WORKSPACE[:2, 1] - padding)))

    def body_position(self, body: int) -> np.ndarray:
        return np.asarray(pb.getBasePositionAndOrientation(body, physicsClientId=self.client)[0])

    def body_pose(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        pos, orn = pb.getBasePositionAndOrientation(body, physicsClientId=self.client)
        return np.asarray(pos), np.asarray(orn)

    def body_yaw(self, body: int) -> float:
        return pb.getEulerFromQuaternion(self.body_pose(body)[1])[2]

    def bodies_touch(self, body_a: int, body_b: int, distance: float = 0.002) -> bool:
        """Whether two bodies are in contact or closer than ``distance`` metres."""
        return len(pb.getClosestPoints(body_a, body_b, distance, physicsClientId=self.client)) > 0

    # ======================================================================================= robot helpers
    @property
    def gripper_position(self) -> np.ndarray:
        """Measured TCP position ``(3,)``."""
        return self.robot.tcp_pose()[0]

    @property
    def gripper_yaw(self) -> float:
        """Commanded gripper yaw (radians); the hand follows it to ~1e-3 rad."""
        return self._yaw

    def is_holding(self, body: int | None = None) -> bool:
        """Whether the gripper holds ``body`` (default: any active object)."""
        bodies = self._active if body is None else [body]
        return any(self.robot.is_holding(b) for b in bodies)

    def move_action(
        self,
        target_pos,
        target_yaw: float | None = None,
        opening: float = 1.0,
        yaw_period: float = math.pi,
    ) -> np.ndarray:
        """The expert's move toward a waypoint: each component clipped to its bound, in action units ``(5,)``.

        :param target_pos: TCP target ``(3,)`` (metres, world).
        :param target_yaw: gripper yaw target (None keeps the yaw); reached along the shortest way modulo
            ``yaw_period`` (pi for the symmetric gripper; pi/2 to align with a cube).
        :param opening: gripper opening in [0, 1].
        """
        action = np.zeros(self.action_layout.dim, dtype=np.float32)
        delta = (np.asarray(target_pos, dtype=np.float64) - self.gripper_position) / STEP_SIZE
        action[self._move_indices] = np.clip(delta, -1.0, 1.0)
        if target_yaw is not None:
            turn = wrap_angle(target_yaw - self._yaw, yaw_period) / self.dtheta_scale
            action[self._yaw_index] = np.clip(turn, -1.0, 1.0)
        action[self._gripper_index] = 2.0 * float(np.clip(opening, 0.0, 1.0)) - 1.0
        return action

    def sweep_action(
        self,
        start_xy,
        end_xy,
        z_low: float,
        yaw: float,
        opening: float = 1.0,
        z_travel: float = 0.1,
        lane: float = 0.015,
    ) -> np.ndarray:
        """A reactive expert for a planar sweep (pushing or pulling along a line): from any state, go up to
        ``z_travel``, over ``start_xy``, down to ``z_low``, then along the line to ``end_xy``. The gripper counts as
        sweeping (and keeps going) while it is low and within ``lane`` metres of the line, from just behind
        ``start_xy`` on. ``yaw`` and ``opening`` are held throughout."""
        start, end = np.asarray(start_xy, dtype=np.float64), np.asarray(end_xy, dtype=np.float64)
        length = float(np.linalg.norm(end - start))
        direction = (end - start) / max(length, 1e-9)
        gripper = self.gripper_position
        rel = gripper[:2] - start
        along = float(rel @ direction)
        lateral = abs(float(rel[0] * direction[1] - rel[1] * direction[0]))
        if lateral < lane and -0.01 <= along <= length and gripper[2] < z_low + 0.02:
            target = [*end, z_low]
        elif np.linalg.norm(rel) < 0.01:
            target = [*start, z_low]
        elif gripper[2] < z_travel - 0.02:
            target = [*gripper[:2], z_travel]
        else:
            target = [*start, z_travel]
        return self.move_action(target, yaw, opening)

    def reached(self, target_pos, tolerance: float = STEP_SIZE) -> bool:
        """Whether the rest of the move to ``target_pos`` is below ``tolerance`` (one step) in every axis."""
        return bool(np.all(np.abs(np.asarray(target_pos) - self.gripper_position) <= tolerance))

    # ============================================================================================ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        for _ in range(1000):
            pb.restoreState(self._snapshot, physicsClientId=self.client)
            self._active = list(self.objects)
            self._reset_scene(self.np_random)
            if self.init_sector is None or self._in_sector(self.scene_angle()):
                break
        else:
            raise RuntimeError(f"no initial scene of {self.task_name} in init_sector={self.init_sector} in 1000 draws")
        self._yaw = 0.0
        self.robot.teleport(np.array([*WORKSPACE_CENTRE, START_Z]), self._yaw, MAX_OPENING)
        self.rotate_scene(self.init_rotation)
        self._steps = 0
        self._needs_reset = False
        return self._encoded(self._observation()), {"is_success": False, "invalid_sim": False}

    def step(self, action):
        if self._needs_reset:
            raise RuntimeError("call reset() before step() (and after an episode has ended)")
        action = np.asarray(action, dtype=np.float64)
        if action.shape != self.action_space.shape:
            raise ValueError(
                f"action must have shape {self.action_space.shape} = {list(self.action_layout.names)}, "
                f"got shape {action.shape}"
            )
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action must be finite, got {action}")
        action = np.clip(action, -1.0, 1.0)
        move = action[self._move_indices] * STEP_SIZE
        tcp = self.gripper_position
        target = np.clip(tcp + move, WORKSPACE[:, 0], WORKSPACE[:, 1])
        turn = action[self._yaw_index] * self.dtheta_scale
        yaw = self._yaw + turn
        if not YAW_RANGE[0] <= yaw <= YAW_RANGE[1]:
            # The gripper looks and acts the same half a turn around: re-seat the arm with the hand there (same TCP,
            # same finger opening; the arm is nearly at rest between actions), then turn as asked.
            half_turn = math.copysign(math.pi, yaw)
            self._yaw, yaw = self._yaw - half_turn, yaw - half_turn
            self.robot.teleport(self.gripper_position, self._yaw, self.robot.opening())
        self._yaw = yaw
        self.robot.set_gripper((action[self._gripper_index] + 1.0) / 2.0 * MAX_OPENING)
        start, path = self.robot.plan_arm(target, self._yaw)
        ramp = self.n_substeps - 3
        moving, strained, unstrained = True, 0, start
        for i in range(self.n_substeps):
            if moving and i < ramp:  # smoothstep profile: no velocity jump at either end (held objects do not slip)
                s = (i + 1) / ramp
                self.robot.drive_arm(path(s * s * (3.0 - 2.0 * s)))
            pb.stepSimulation(physicsClientId=self.client)
            if moving:
                contacts = self.robot.contact_forces()
                pressed, pushed = (False, False) if contacts is None else _strain(*contacts, tcp, target - tcp, turn)
                strained = strained + 1 if pushed else 0
                if pressed or strained >= PUSH_SUBSTEPS:  # stop, back where the strain began
                    self.robot.drive_arm(unstrained)
                    moving = False
                elif not strained:
                    unstrained = self.robot.arm_targets
        self._steps += 1

        valid = self._generic_sim_valid(target) and self._sim_valid()
        success = valid and bool(self._is_success())
        terminated = success or not valid
        truncated = not terminated and self._max_steps is not None and self._steps >= self._max_steps
        self._needs_reset = terminated or truncated
        obs = self._encoded(self._observation() if valid else np.zeros(self.observation_space.shape, np.float32))
        return obs, float(success), terminated, truncated, {"is_success": success, "invalid_sim": not valid}

    @property
    def _max_steps(self) -> int | None:
        if self._max_steps_kwarg is not None:
            return self._max_steps_kwarg
        return None if self.spec is not None else DEFAULT_MAX_EPISODE_STEPS

    def render(self) -> np.ndarray | None:
        """``render_mode="rgb_array"``: the front view (uint8 ``(224, 224, 3)``)."""
        if self.render_mode == "rgb_array":
            return self.render_front_view()
        return None

    def close(self) -> None:
        if pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.camera.close()

    # ===================================================================================== teacher methods
    def planner_action(self) -> np.ndarray:
        """The scripted expert's action for the current state, float32 ``(5,)`` in [-1, 1]."""
        return np.clip(np.asarray(self._planner_action(), dtype=np.float32), -1.0, 1.0)

    def render_front_view(self) -> np.ndarray:
        """A fixed third-person RGB image of the arm and the scene, uint8 ``(224, 224, 3)``."""
        return front_view(self.client, 224)

    # ========================================================================================== symmetry
    def rotate_scene(self, quarter_turns: int) -> None:
        """Turn the current physical scene by ``quarter_turns * 90`` degrees about the workspace centre: object poses
        and velocities, the gripper pose (its yaw taken modulo pi, finger opening kept), and the task state. The arm
        is re-solved for the turned TCP pose at rest (its joint velocities, small after an action, are not kept)."""
        k = int(quarter_turns) % 4
        if k == 0:
            return
        turn = pb.getQuaternionFromEuler([0, 0, k * math.pi / 2])
        for body in self._active:
            pos, orn = self.body_pose(body)
            lin, ang = pb.getBaseVelocity(body, physicsClientId=self.client)
            new_pos = rotate_points(pos, k)
            lin_r = rotate_points(np.asarray(lin) + [*WORKSPACE_CENTRE, 0], k) - [*WORKSPACE_CENTRE, 0]
            ang_r = rotate_points(np.asarray(ang) + [*WORKSPACE_CENTRE, 0], k) - [*WORKSPACE_CENTRE, 0]
            pb.resetBasePositionAndOrientation(
                body, list(new_pos), _quat_multiply(turn, orn), physicsClientId=self.client
            )
            pb.resetBaseVelocity(body, list(lin_r), list(ang_r), physicsClientId=self.client)
        opening, opening_target = self.robot.opening(), self.robot.opening_target
        self._yaw = wrap_angle(self._yaw + k * math.pi / 2, math.pi)
        self.robot.teleport(rotate_points(self.gripper_position, k), self._yaw, opening)
        self.robot.set_gripper(opening_target)
        self._rotate_task_state(k)

    def scene_state(self) -> dict[str, np.ndarray]:
        """The physical state as arrays: ``gripper_pos (3,)``, ``gripper_yaw ()`` (modulo pi, in [-pi/2, pi/2)),
        ``opening ()``, ``holding ()``, ``object_pos (n, 3)``, ``object_orn (n, 4)`` (xyzw) for the active objects,
        ``object_joints (n_joints,)`` and ``task_<name>`` world points from ``_task_points``."""
        poses = [self.body_pose(body) for body in self._active]
        joints = [
            pb.getJointState(body, j, physicsClientId=self.client)[0]
            for body in self._active
            for j in range(pb.getNumJoints(body, physicsClientId=self.client))
        ]
        state = {
            "gripper_pos": self.gripper_position,
            "gripper_yaw": np.array(wrap_angle(self.robot.tcp_pose()[1], math.pi)),
            "opening": np.array(self.robot.opening()),
            "holding": np.array(float(self.is_holding())),
            "object_pos": np.array([p for p, _ in poses]).reshape(-1, 3),
            "object_orn": np.array([q for _, q in poses]).reshape(-1, 4),
            "object_joints": np.array(joints),
        }
        state.update({f"task_{name}": np.asarray(v, dtype=np.float64) for name, v in self._task_points().items()})
        return state

    # ========================================================================================== internals
    def _in_sector(self, angle: float) -> bool:
        lo, hi = self.init_sector
        return (angle - lo) % (2 * math.pi) < (hi - lo)

    def _generic_sim_valid(self, target: np.ndarray) -> bool:
        """BulletArm's rule: every movable object not held has its centre inside the workspace square (and
        below 0.6 m); plus finite poses and a TCP that followed its target."""
        lo = np.array([*WORKSPACE[:2, 0], -0.05])
        hi = np.array([*WORKSPACE[:2, 1], 0.6])
        for body in self._active:
            pos = self.body_position(body)
            if not np.all(np.isfinite(pos)):
                return False
            if body in self._movable and not (np.all(pos >= lo) and np.all(pos <= hi)) and not self.is_holding(body):
                return False
        tcp = self.gripper_position
        return bool(np.all(np.isfinite(tcp)) and np.linalg.norm(tcp - target) < 0.1)

    def _encoded(self, obs: np.ndarray) -> np.ndarray:
        """The ``[0, 1]`` float32 observation in ``obs_dtype``: as is, or rounded to ``0..255`` for ``"uint8"``."""
        if self.obs_dtype == "uint8":
            return np.round(obs * 255.0).astype(np.uint8)
        return obs

    def _observation(self) -> np.ndarray:
        tcp, yaw = self.robot.tcp_pose()
        heights = self.camera.render(tcp[:2])
        paint_gripper(heights, self.camera.offsets, yaw, self.robot.opening(), max(tcp[2], 0.0))
        holding = np.full_like(heights, float(self.is_holding()))
        return np.clip(np.stack([heights, holding]), 0.0, 1.0)
