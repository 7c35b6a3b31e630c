"""A small LEGO-NXT-like differential-drive robot with a forward camera, moved kinematically in PyBullet."""

from dataclasses import dataclass

import numpy as np
import pybullet as p
from pybullet_utils.bullet_client import BulletClient


@dataclass(frozen=True)
class RobotSpec:
    """
    Dimensions and motor of the robot (defaults: an NXT base, ~0.2 m long).

    :param chassis_half: half extents of the chassis box (forward, lateral, vertical), metres
    :param wheel_radius: metres (the NXT's 56 mm wheel)
    :param track: distance between the wheels, metres
    :param max_wheel_speed: wheel speed at power 100, rad/s (NXT motor: ~170 rpm)
    :param camera_height: height of the camera above the floor, metres
    :param camera_fov: vertical field of view, degrees (a Raspberry Pi camera: ~41)
    :param mass: kg; > 0, or PyBullet reports no contacts with the static walls
    """

    chassis_half: tuple[float, float, float] = (0.09, 0.05, 0.035)
    wheel_radius: float = 0.028
    track: float = 0.12
    max_wheel_speed: float = 17.8
    camera_height: float = 0.11
    camera_fov: float = 41.0
    mass: float = 0.6

    @property
    def radius(self) -> float:
        """Radius of a circle around the whole footprint (chassis and wheels), metres."""
        lateral = self.track / 2 + 0.012
        return float(np.hypot(self.chassis_half[0], max(self.chassis_half[1], lateral)))


def _quaternion(heading: float) -> list[float]:
    return [0.0, 0.0, float(np.sin(heading / 2)), float(np.cos(heading / 2))]


class DiffDriveRobot:
    """
    The robot in one PyBullet client. Its pose is (x, y, heading); it moves kinematically: every
    motion is cut into short sub-moves (at most ``max_substep`` metres and ``max_subturn`` radians),
    each checked for contact with the solid bodies, and a motion stops at the last free sub-move, so
    it never passes through a wall at any speed.

    Two ways to drive it: :meth:`move` (a distance and a turn, what the discrete actions use) and
    :meth:`drive` (two wheel powers in [-100, 100] for a duration, what the NXT twin uses). Both
    count wheel rotation in degrees (:attr:`tacho`), as the NXT's tachometers do; wheels do not
    turn while the robot is blocked.

    :param client: the PyBullet client
    :param spec: dimensions
    :param max_substep: longest unchecked sub-move, metres
    :param max_subturn: largest unchecked sub-turn, radians
    """

    def __init__(
        self,
        client: BulletClient,
        spec: RobotSpec | None = None,
        max_substep: float = 0.01,
        max_subturn: float = np.deg2rad(5),
    ) -> None:
        self.client = client
        self.spec = RobotSpec() if spec is None else spec
        self.max_substep = max_substep
        self.max_subturn = max_subturn
        self.body = self._build()
        self.pose = np.zeros(3)
        self.tacho = np.zeros(2)
        self._base_z = self.spec.wheel_radius + 0.012
        self._projection: list[float] | None = None
        self._image_size: tuple[int, int] | None = None

    def _build(self) -> int:
        c, s = self.client, self.spec
        hx, hy, hz = s.chassis_half
        chassis_z = s.wheel_radius + 0.012  # chassis centre above the floor
        # The footprint collides as its bounding circle, the oracle's model: turning in place is then
        # never blocked. With the box, a robot that drove up to a wall could not sweep its front
        # corners round and stayed wedged for good (39 of 40 random walks behind a low barrier).
        chassis = c.createCollisionShape(p.GEOM_CYLINDER, radius=s.radius, height=2 * hz)
        chassis_visual = c.createVisualShape(p.GEOM_BOX, halfExtents=[hx, hy, hz], rgbaColor=[0.95, 0.55, 0.1, 1])
        wheel = c.createCollisionShape(p.GEOM_CYLINDER, radius=s.wheel_radius, height=0.02)
        wheel_visual = c.createVisualShape(
            p.GEOM_CYLINDER, radius=s.wheel_radius, length=0.02, rgbaColor=[0.1, 0.1, 0.1, 1]
        )
        caster = c.createCollisionShape(p.GEOM_SPHERE, radius=0.012)
        caster_visual = c.createVisualShape(p.GEOM_SPHERE, radius=0.012, rgbaColor=[0.7, 0.7, 0.7, 1])
        axle = c.getQuaternionFromEuler([np.pi / 2, 0, 0])
        wheel_z = s.wheel_radius - chassis_z
        body = c.createMultiBody(
            baseMass=s.mass,
            baseCollisionShapeIndex=chassis,
            baseVisualShapeIndex=chassis_visual,
            basePosition=[0, 0, chassis_z],
            linkMasses=[0.05, 0.05, 0.02],
            linkCollisionShapeIndices=[wheel, wheel, caster],
            linkVisualShapeIndices=[wheel_visual, wheel_visual, caster_visual],
            linkPositions=[[0.03, s.track / 2, wheel_z], [0.03, -s.track / 2, wheel_z], [-0.07, 0, 0.012 - chassis_z]],
            linkOrientations=[axle, axle, [0, 0, 0, 1]],
            linkInertialFramePositions=[[0, 0, 0]] * 3,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * 3,
            linkParentIndices=[0, 0, 0],
            linkJointTypes=[p.JOINT_REVOLUTE, p.JOINT_REVOLUTE, p.JOINT_FIXED],
            linkJointAxis=[[0, 0, 1], [0, 0, 1], [0, 0, 1]],
        )
        return body

    # --- pose and contacts ------------------------------------------------------------------

    def place(self, x: float, y: float, heading: float) -> bool:
        """
        Put the robot at a pose.

        :return: whether it touches a solid body there
        """
        self.pose = np.array([x, y, heading], dtype=np.float64)
        self._set_body_pose(self.pose)
        return self.in_contact()

    def _set_body_pose(self, pose: np.ndarray) -> None:
        self.client.resetBasePositionAndOrientation(self.body, [pose[0], pose[1], self._base_z], _quaternion(pose[2]))

    def in_contact(self) -> bool:
        """:return: whether the robot penetrates a solid body at its current pose"""
        self.client.performCollisionDetection()
        return any(cp[2] != self.body and cp[8] < 0 for cp in self.client.getContactPoints(bodyA=self.body))

    def touching_ahead(self, margin: float = 0.01) -> bool:
        """
        What a front bumper feels.

        :param margin: metres of travel the bumper gives before it closes
        :return: whether driving ``margin`` metres straight ahead would touch a solid body
        """
        heading = self.pose[2]
        self._set_body_pose(self.pose + margin * np.array([np.cos(heading), np.sin(heading), 0.0]))
        touching = self.in_contact()
        self._set_body_pose(self.pose)
        return touching

    # --- motion -------------------------------------------------------------------------------

    def move(self, distance: float, turn: float) -> tuple[bool, float, float]:
        """
        Turn in place by ``turn`` radians, then drive ``distance`` metres straight ahead.

        :return: (collided, distance driven, angle turned): a blocked motion stops at contact
        """
        turned, collided = 0.0, False
        if self._clear_between(self.pose[:2], self.pose[:2]):
            self._commit(self.pose + np.array([0.0, 0.0, turn]))
            turned = turn
        else:
            n = max(1, int(np.ceil(abs(turn) / self.max_subturn)))
            for _ in range(n):
                if not self._try(np.array([0.0, 0.0, turn / n])):
                    collided = True
                    break
                turned += turn / n
        driven = 0.0
        if not collided:
            direction = np.array([np.cos(self.pose[2]), np.sin(self.pose[2]), 0.0])
            if self._clear_between(self.pose[:2], self.pose[:2] + distance * direction[:2]):
                self._commit(self.pose + distance * direction)
                driven = distance
            else:
                n = max(1, int(np.ceil(abs(distance) / self.max_substep)))
                for _ in range(n):
                    if not self._try(distance / n * direction):
                        collided = True
                        break
                    driven += distance / n
        half_track = self.spec.track / 2
        self.tacho += np.rad2deg((driven + np.array([-1.0, 1.0]) * turned * half_track) / self.spec.wheel_radius)
        return collided, driven, turned

    def drive(self, left_power: float, right_power: float, duration: float, dt: float = 0.01) -> bool:
        """
        Run the two wheel motors at constant power for ``duration`` seconds (unicycle kinematics).

        :param left_power: left motor power, -100 to 100
        :param right_power: right motor power, -100 to 100
        :param duration: seconds
        :param dt: longest integration step, seconds (the steps divide ``duration`` evenly)
        :return: whether the robot was blocked by contact at some point
        """
        powers = np.clip([left_power, right_power], -100.0, 100.0)
        omega = powers / 100.0 * self.spec.max_wheel_speed  # wheel rad/s
        r, track = self.spec.wheel_radius, self.spec.track
        speed = r * (omega[0] + omega[1]) / 2
        yaw_rate = r * (omega[1] - omega[0]) / track
        # Exactly ``duration``: the twin cuts a motion at a tachometer limit between two steps.
        steps = max(1, int(np.ceil(duration / dt - 1e-9)))
        dt = duration / steps
        blocked = False
        for _ in range(steps):
            heading = self.pose[2] + yaw_rate * dt / 2
            delta = np.array([speed * dt * np.cos(heading), speed * dt * np.sin(heading), yaw_rate * dt])
            if self._try(delta):
                self.tacho += np.rad2deg(omega * dt)
            else:
                blocked = True
        return blocked

    def _try(self, delta: np.ndarray) -> bool:
        """Apply one short sub-move if it stays free of contact; return whether it did."""
        candidate = self.pose + delta
        self._set_body_pose(candidate)
        if self.in_contact():
            self._set_body_pose(self.pose)
            return False
        self.pose = candidate
        return True

    def _clear_between(self, start: np.ndarray, end: np.ndarray) -> bool:
        """
        Broad phase: whether no solid body's bounding box comes near the robot's footprint circle
        anywhere on the straight path from ``start`` to ``end`` (then no sub-move can touch one).
        """
        reach = self.spec.radius + 0.005
        low = [min(start[0], end[0]) - reach, min(start[1], end[1]) - reach, 0.0]
        high = [max(start[0], end[0]) + reach, max(start[1], end[1]) + reach, self.spec.camera_height]
        overlapping = self.client.getOverlappingObjects(low, high) or ()
        return all(body == self.body for body, _ in overlapping)

    def _commit(self, pose: np.ndarray) -> None:
        self.pose = np.asarray(pose, dtype=np.float64)
        self._set_body_pose(self.pose)

    # --- camera -------------------------------------------------------------------------------

    def camera_image(
        self,
        width: int,
        height: int,
        light_direction: tuple[float, float, float] = (0.4, -0.3, 1.0),
        light_ambient: float = 0.6,
        light_diffuse: float = 0.4,
    ) -> np.ndarray:
        """
        Render the forward camera with TinyRenderer (no shadows).

        :param width: pixels
        :param height: pixels
        :param light_direction: direction of the light
        :param light_ambient: ambient light coefficient
        :param light_diffuse: diffuse light coefficient
        :return: (height, width, 3) uint8 RGB
        """
        if self._image_size != (width, height):
            self._projection = self.client.computeProjectionMatrixFOV(self.spec.camera_fov, width / height, 0.02, 6.0)
            self._image_size = (width, height)
        x, y, heading = self.pose
        forward = np.array([np.cos(heading), np.sin(heading)])
        # The eye sits just in front of the chassis: inside a link, TinyRenderer can freeze.
        eye = [*(np.array([x, y]) + forward * (self.spec.chassis_half[0] + 0.01)), self.spec.camera_height]
        target = [eye[0] + forward[0], eye[1] + forward[1], self.spec.camera_height - 0.02]
        view = self.client.computeViewMatrix(eye, target, [0, 0, 1])
        _, _, rgba, _, _ = self.client.getCameraImage(
            width,
            height,
            view,
            self._projection,
            shadow=0,
            lightDirection=list(light_direction),
            lightAmbientCoeff=light_ambient,
            lightDiffuseCoeff=light_diffuse,
            lightSpecularCoeff=0.0,
            renderer=p.ER_TINY_RENDERER,
            flags=p.ER_NO_SEGMENTATION_MASK,
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3].copy()
