"""The two cameras of every task: the student's top-down heightmap and the teacher's front-view RGB image.

Heightmap (student, eye-in-hand)
    An orthographic top-down depth image centred on the gripper, ``size x size`` pixels covering
    ``side x side`` metres (1.5x the workspace width by default). Pixel values are metric heights in metres
    above the floor (the floor and empty space read 0). Rows follow world +x, columns world +y (the
    convention of :mod:`sb3_symvd.symmetry`): pixel ``(i, j)`` samples the world point
    ``centre + ((i - (size - 1) / 2) * pixel, (j - (size - 1) / 2) * pixel)``, so the image centre lies on a
    pixel corner and a 90 degree turn of the scene about the gripper is exactly ``torch.rot90(img, 1, (-2, -1))``.

    Speed: TinyRenderer costs ~20 ms per image when the floor plane and the arm meshes are in view but well under
    1 ms for a handful of task objects. So the heightmap is rendered in a *separate* pybullet client that holds
    only visual twins of the task objects (poses copied from the physics client before each render); the floor is
    the constant height 0, and the gripper is painted analytically (:func:`paint_gripper`).

Front view (teacher, VLA input)
    A fixed perspective RGB camera in front of the workspace looking back at the arm, rendered in the physics
    client itself (arm, floor and objects), ``224 x 224 x 3`` uint8. It is rendered only when asked for.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pybullet as pb

#: Camera height above the floor for the heightmap (metres); everything up to ``_CAMERA_Z * 2/3`` is visible.
_CAMERA_Z = 1.0


class HeightmapCamera:
    """Orthographic top-down heights from a private render-only pybullet client.

    :param size: image side in pixels (even, so that the centre lies on a pixel corner).
    :param side: image side in metres.
    """

    def __init__(self, size: int, side: float):
        if size < 2 or size % 2:
            raise ValueError(f"obs_size must be an even integer >= 2 (the image centre is a pixel corner), got {size}")
        self.size = size
        self.side = float(side)
        self.pixel = self.side / size
        self.client = pb.connect(pb.DIRECT)
        # OpenGL orthographic projection (column-major), near 0 and far 1 in front of the camera.
        self._projection = [2 / side, 0, 0, 0, 0, 2 / side, 0, 0, 0, 0, -2.0, 0, 0, 0, -1.0, 1]
        # pybullet linearises the depth buffer as if the matrix were a perspective one with these planes
        # (read off its entries 10 and 14), so invert that mapping.
        a, b = -self._projection[10], -self._projection[14]
        self._near, self._far = b / (a + 1.0), b / (a - 1.0)
        self._twins: list[tuple[int, int, int]] = []  # (physics client, physics body, twin body)
        offsets = (np.arange(size) - (size - 1) / 2.0) * self.pixel
        #: World offsets of the pixel centres from the image centre, ``(size, size, 2)`` as (dx, dy).
        self.offsets = np.stack(np.meshgrid(offsets, offsets, indexing="ij"), axis=-1)

    def add_twin(self, create: Callable[[int], int], physics_client: int | None = None, physics_body: int = -1) -> int:
        """Create a visual twin with ``create(render_client) -> body id``; if ``physics_body`` is given its pose (and
        joint positions) are copied from the physics client before every render. Returns the twin's body id."""
        twin = create(self.client)
        if physics_client is not None and physics_body >= 0:
            self._twins.append((physics_client, physics_body, twin))
        return twin

    def set_pose(self, twin: int, position, orientation=(0.0, 0.0, 0.0, 1.0)) -> None:
        """Place a render-only body (e.g. a goal marker) in the heightmap scene."""
        pb.resetBasePositionAndOrientation(twin, position, orientation, physicsClientId=self.client)

    def sync(self) -> None:
        """Copy the poses and joint positions of all tracked physics bodies onto their twins."""
        for client, body, twin in self._twins:
            pos, orn = pb.getBasePositionAndOrientation(body, physicsClientId=client)
            pb.resetBasePositionAndOrientation(twin, pos, orn, physicsClientId=self.client)
            for joint in range(pb.getNumJoints(body, physicsClientId=client)):
                q = pb.getJointState(body, joint, physicsClientId=client)[0]
                pb.resetJointState(twin, joint, q, physicsClientId=self.client)

    def render(self, centre_xy: np.ndarray) -> np.ndarray:
        """Heights in metres above the floor, float32 ``(size, size)``, centred on ``centre_xy``."""
        self.sync()
        # TinyRenderer samples pixel corners; shift by half a pixel so that pixel centres are symmetric about the
        # centre (rows run along -up = +x, columns along +y).
        cx = float(centre_xy[0]) - 0.5 * self.pixel
        cy = float(centre_xy[1]) + 0.5 * self.pixel
        view = pb.computeViewMatrix([cx, cy, _CAMERA_Z], [cx, cy, 0.0], [-1.0, 0.0, 0.0], physicsClientId=self.client)
        _, _, _, depth, _ = pb.getCameraImage(
            self.size,
            self.size,
            view,
            self._projection,
            renderer=pb.ER_TINY_RENDERER,
            flags=pb.ER_NO_SEGMENTATION_MASK,
            physicsClientId=self.client,
        )
        depth = np.asarray(depth, dtype=np.float64).reshape(self.size, self.size)
        distance = self._far * self._near / (self._far - (self._far - self._near) * depth)
        return np.clip(_CAMERA_Z - distance, 0.0, None).astype(np.float32)

    def close(self) -> None:
        if pb.isConnected(self.client):
            pb.disconnect(self.client)


def paint_gripper(
    heights: np.ndarray,
    offsets: np.ndarray,
    yaw: float,
    opening: float,
    height: float,
    finger_size: tuple[float, float] = (0.02, 0.015),
) -> None:
    """Paint the two finger footprints of a parallel gripper centred in the image (in place, max with the scene).

    :param heights: ``(H, W)`` heights to paint into.
    :param offsets: ``(H, W, 2)`` world offsets of the pixel centres from the gripper (``HeightmapCamera.offsets``).
    :param yaw: gripper yaw; the fingers close along ``(-sin yaw, cos yaw)`` (world +y at yaw 0).
    :param opening: distance between the finger pads in metres.
    :param height: the value painted for the fingers (the env uses the TCP's height above the floor).
    :param finger_size: (length along the jaw, thickness across it) of one finger in metres.
    """
    half_len, thick = finger_size[0] / 2, finger_size[1]
    inner = opening / 2
    # only the central window that can contain a finger (symmetric about the centre, so exact under rot90)
    size = heights.shape[0]
    pixel = abs(offsets[1, 0, 0] - offsets[0, 0, 0])
    half = min(size // 2, int(np.ceil(np.hypot(half_len, inner + thick) / pixel)) + 1)
    window = slice(size // 2 - half, size // 2 + half)
    local = offsets[window, window]
    c, s = np.cos(yaw), np.sin(yaw)
    along = local[..., 0] * c + local[..., 1] * s  # along the jaw (the gripper's x axis)
    across = np.abs(-local[..., 0] * s + local[..., 1] * c)  # along the closing direction
    mask = (np.abs(along) <= half_len) & (across >= inner) & (across <= inner + thick)
    view = heights[window, window]
    view[mask] = np.maximum(view[mask], np.float32(height))


def front_view(client: int, size: int = 224, target=(0.35, 0.0, 0.15)) -> np.ndarray:
    """A fixed third-person RGB view from in front of the workspace (+x) looking back at the arm, uint8
    ``(size, size, 3)``."""
    view = pb.computeViewMatrixFromYawPitchRoll(
        cameraTargetPosition=list(target), distance=1.1, yaw=90.0, pitch=-30.0, roll=0.0, upAxisIndex=2
    )
    projection = pb.computeProjectionMatrixFOV(fov=50.0, aspect=1.0, nearVal=0.05, farVal=3.0)
    _, _, rgba, _, _ = pb.getCameraImage(
        size,
        size,
        view,
        projection,
        renderer=pb.ER_TINY_RENDERER,
        flags=pb.ER_NO_SEGMENTATION_MASK,
        physicsClientId=client,
    )
    return np.asarray(rgba, dtype=np.uint8).reshape(size, size, 4)[..., :3].copy()
