"""The capture scene as display primitives (pure: numpy + the CasADi model, no ROS).

A scene is a list of :class:`Primitive` (box, sphere, cylinder, arrow, line list/strip, sphere
list) in frame ``world`` (the paper's F0), each with a stable namespace and id, so a viewer
updates it in place.  Two builders draw what each producer knows:

* :class:`TruthScene` (the simulator): the base box, every arm link (from the kinematics of the
  one CasADi model, planar and spatial, every body of the tree), the joints, the end effector,
  the target box, its grasp point and grasp axis (outward, Eq. 9's ``a`` in the target frame), and
  the end-effector trail.
* :class:`PlanScene` (the planner): the predicted capture pose (target box at t_f, grasp point and
  grasp axis at t_f) and the planned end-effector path.

Units: m; quaternions [qx, qy, qz, qw].  Colours are RGBA in [0, 1].
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from capture_planner.core.config import Scenario
from capture_planner.core.dynamics import FreeFloatingDynamics
from capture_planner.core.numeric import FastFunction
from capture_planner.core.target import TargetProperties, quat_to_rot, rot_to_quat


class Shape(IntEnum):
    """Primitive kinds; the values are visualization_msgs/Marker's type constants."""

    ARROW = 0
    CUBE = 1
    SPHERE = 2
    CYLINDER = 3
    LINE_STRIP = 4
    LINE_LIST = 5
    SPHERE_LIST = 7


# Namespaces (stable: a viewer replaces a primitive with the same namespace and id).
TRUTH_PREFIX = "truth/"  # drawn by the simulator
PLAN_PREFIX = "plan/"  # drawn by the planner
NS_BASE = "truth/base"
NS_LINKS = "truth/arm_links"
NS_SKELETON = "truth/arm"
NS_JOINTS = "truth/joints"
NS_END_EFFECTOR = "truth/end_effector"
NS_TARGET = "truth/target"
NS_GRASP_POINT = "truth/grasp_point"
NS_GRASP_AXIS = "truth/grasp_axis"
NS_TIP_TRAIL = "truth/tip_trail"
NS_PREDICTED_TARGET = "plan/predicted_target"
NS_PREDICTED_GRASP = "plan/predicted_grasp_point"
NS_PREDICTED_AXIS = "plan/predicted_grasp_axis"
NS_PLANNED_PATH = "plan/planned_tip_path"

TRUTH_NAMESPACES = (NS_BASE, NS_LINKS, NS_SKELETON, NS_JOINTS, NS_END_EFFECTOR, NS_TARGET,
                    NS_GRASP_POINT, NS_GRASP_AXIS, NS_TIP_TRAIL)
PLAN_NAMESPACES = (NS_PREDICTED_TARGET, NS_PREDICTED_GRASP, NS_PREDICTED_AXIS, NS_PLANNED_PATH)

BASE_COLOR = (0.55, 0.6, 0.7, 1.0)
LINK_COLOR = (0.95, 0.6, 0.1, 1.0)
JOINT_COLOR = (0.2, 0.2, 0.2, 1.0)
TIP_COLOR = (0.1, 0.7, 0.2, 1.0)
TARGET_COLOR = (0.3, 0.45, 0.85, 0.8)
GRASP_COLOR = (0.9, 0.1, 0.1, 1.0)
TRAIL_COLOR = (0.1, 0.7, 0.2, 0.8)
PREDICTED_COLOR = (0.6, 0.3, 0.8, 0.3)
PLAN_PATH_COLOR = (0.6, 0.3, 0.8, 0.9)

LINK_DIAMETER = 0.06  # m, drawn thickness of the arm links
JOINT_DIAMETER = 0.1  # m
TIP_DIAMETER = 0.07  # m
GRASP_DIAMETER = 0.08  # m
GRASP_AXIS_LENGTH = 0.3  # m
LINE_WIDTH = 0.015  # m


@dataclass(frozen=True)
class Primitive:
    """One display primitive in ``world``: pose of its centre (position [m], quaternion), scale
    [m] (box: side lengths; sphere/cylinder: diameters and length; arrow: shaft diameter, head
    diameter, head length; lines: width), colour, and ``points`` (k, 3) for arrows (tail, head)
    and point lists (in world: the pose is the identity then)."""

    ns: str
    id: int
    shape: Shape
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    orientation: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    scale: np.ndarray = field(default_factory=lambda: np.ones(3))
    color: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    points: np.ndarray | None = None

    @property
    def key(self) -> tuple[str, int]:
        return (self.ns, self.id)


def quaternion_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Shortest-arc rotation [qx, qy, qz, qw] taking direction ``a`` to direction ``b``."""
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    c = float(np.dot(a, b))
    if c < -1.0 + 1e-12:  # opposite: half turn about any axis normal to a
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return np.r_[axis, 0.0]
    q = np.r_[np.cross(a, b), 1.0 + c]
    return q / np.linalg.norm(q)


def segment_cylinder(ns: str, id_: int, p: np.ndarray, q: np.ndarray, diameter: float,
                     color: tuple[float, float, float, float]) -> Primitive | None:
    """A cylinder from point ``p`` to ``q`` (None when they coincide)."""
    d = np.asarray(q, float) - np.asarray(p, float)
    length = float(np.linalg.norm(d))
    if length < 1e-9:
        return None
    return Primitive(ns, id_, Shape.CYLINDER, position=0.5 * (np.asarray(p) + np.asarray(q)),
                     orientation=quaternion_between(np.array([0.0, 0.0, 1.0]), d),
                     scale=np.array([diameter, diameter, length]), color=color)


def arrow(ns: str, id_: int, tail: np.ndarray, head: np.ndarray,
          color: tuple[float, float, float, float]) -> Primitive:
    """An arrow from ``tail`` to ``head`` (world points)."""
    return Primitive(ns, id_, Shape.ARROW, scale=np.array([0.02, 0.04, 0.06]), color=color,
                     points=np.vstack([tail, head]).astype(float))


def target_box(ns: str, position: np.ndarray, orientation: np.ndarray, half_size: float,
               planar: bool, color: tuple[float, float, float, float]) -> Primitive:
    """The target drawn as a cube of side 2 ``half_size`` (a square slab in planar scenes)."""
    side = 2.0 * half_size
    scale = np.array([side, side, 0.2 * side if planar else side])
    q = np.asarray(orientation, float)
    return Primitive(ns, 0, Shape.CUBE, position=np.asarray(position, float),
                     orientation=q / np.linalg.norm(q), scale=scale, color=color)


class RobotKinematics:
    """Numeric forward kinematics of every body and of the end effector, from the one CasADi model
    (``FreeFloatingDynamics.f_body_poses`` / ``f_end_effector``)."""

    def __init__(self, dynamics: FreeFloatingDynamics) -> None:
        self.dyn = dynamics
        self.model = dynamics.model
        self._poses = FastFunction(dynamics.f_body_poses)
        self._ee = FastFunction(dynamics.f_end_effector)
        self._v0 = np.zeros(dynamics.nv)

    def configuration(self, base_pose: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """q from a base pose (planar [x, y, yaw], free [x, y, z, qx, qy, qz, qw]) and joints."""
        return np.r_[np.asarray(base_pose, float), np.asarray(theta, float)]

    def bodies(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(origins (nb, 3), rotations (nb, 3, 3)) of every body frame in world."""
        origins, _, rot = self._poses(q)
        nb = origins.shape[1]
        return origins.T.copy(), rot.reshape(3, nb, 3).transpose(1, 0, 2).copy()

    def end_effector(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(R_e, r_e) of the end-effector frame in world."""
        R, r, _, _ = self._ee(q, self._v0)
        return R, r

    def link_segments(self, q: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """The arm's links as segments between consecutive joint frames (every body with a parent
        on the arm, in body order), then the last body to the end effector."""
        origins, _ = self.bodies(q)
        segments = [(origins[b.parent], origins[i]) for i, b in enumerate(self.model.bodies)
                    if i > 0 and b.parent > 0]
        _, r_e = self.end_effector(q)
        segments.append((origins[self.model.ee_body], r_e))
        return segments


def base_half_extents(scenario: Scenario, model_first_joint: np.ndarray) -> np.ndarray:
    """Half extents of the drawn base box: ``viz.base_half_size`` or a cube reaching the arm's
    first joint (the paper's 1 m base with joint 1 at 0.5 m)."""
    given = np.asarray(scenario["viz.base_half_size"], float)
    if np.all(given > 0):
        return given
    reach = float(np.max(np.abs(model_first_joint))) if np.size(model_first_joint) else 0.0
    half = max(reach, 0.1)
    return np.full(3, half)


TRAIL_SPACING = 5e-3  # m, least distance between trail points
#: The trail is drawn in every TRAIL_EVERY-th scene only (it changes slowly, and with hundreds of
#: points it costs as much as the rest of the scene); a viewer keeps the last one meanwhile.
TRAIL_EVERY = 5


class TipTrail:
    """The end-effector trail: the last ``length`` tip positions, ``TRAIL_SPACING`` apart at
    least (the whole trail is sent with every scene: keep it short)."""

    def __init__(self, length: int) -> None:
        self.points: deque[np.ndarray] = deque(maxlen=max(2, int(length)))

    def add(self, point: np.ndarray) -> None:
        p = np.asarray(point, float)
        if not self.points or float(np.linalg.norm(p - self.points[-1])) >= TRAIL_SPACING:
            self.points.append(p.copy())

    def primitive(self) -> Primitive | None:
        if len(self.points) < 2:
            return None
        return Primitive(NS_TIP_TRAIL, 0, Shape.LINE_STRIP, scale=np.array([LINE_WIDTH, 0, 0]),
                         color=TRAIL_COLOR, points=np.array(self.points))


class TruthScene:
    """The simulator's scene: robot, target and the tip trail at one instant (see module doc)."""

    def __init__(self, scenario: Scenario, dynamics: FreeFloatingDynamics) -> None:
        self.kin = RobotKinematics(dynamics)
        self.model = dynamics.model
        self.target_props = TargetProperties.from_scenario(scenario)
        first = next((b for b in self.model.bodies[1:] if b.parent == 0), None)
        self.base_half = base_half_extents(
            scenario, first.origin[:3, 3] if first is not None else np.zeros(0))
        self.trail = TipTrail(scenario["viz.trail_length"])
        self._builds = 0

    def build(self, base_pose: np.ndarray, theta: np.ndarray, target_position: np.ndarray,
              target_orientation: np.ndarray, trail: bool = True) -> list[Primitive]:
        """Primitives for the robot at (base pose, joint angles) and the target at its pose; adds
        the tip to the trail when ``trail`` (the trail primitive is in every ``TRAIL_EVERY``-th
        scene)."""
        m = self.model
        q = self.kin.configuration(base_pose, theta)
        origins, rot = self.kin.bodies(q)
        R_e, r_e = self.kin.end_effector(q)
        out = [Primitive(NS_BASE, 0, Shape.CUBE, position=origins[0],
                         orientation=rot_to_quat(rot[0]), scale=2.0 * self.base_half,
                         color=BASE_COLOR)]
        segments = self.kin.link_segments(q)
        for k, (p, r) in enumerate(segments):
            cyl = segment_cylinder(NS_LINKS, k, p, r, LINK_DIAMETER, LINK_COLOR)
            if cyl is not None:
                out.append(cyl)
        out.append(Primitive(NS_SKELETON, 0, Shape.LINE_LIST, scale=np.array([LINE_WIDTH, 0, 0]),
                             color=JOINT_COLOR,
                             points=np.array([pt for seg in segments for pt in seg])))
        joints = np.array([origins[i] for i, b in enumerate(m.bodies) if b.dof >= 0])
        out.append(Primitive(NS_JOINTS, 0, Shape.SPHERE_LIST, scale=np.full(3, JOINT_DIAMETER),
                             color=JOINT_COLOR, points=joints))
        out.append(Primitive(NS_END_EFFECTOR, 0, Shape.SPHERE, position=r_e,
                             orientation=rot_to_quat(R_e), scale=np.full(3, TIP_DIAMETER),
                             color=TIP_COLOR))
        out += target_primitives(self.target_props, target_position, target_orientation,
                                 m.planar, (NS_TARGET, NS_GRASP_POINT, NS_GRASP_AXIS),
                                 TARGET_COLOR)
        if trail:
            self.trail.add(r_e)
        tp = self.trail.primitive() if self._builds % TRAIL_EVERY == 0 else None
        self._builds += 1
        if tp is not None:
            out.append(tp)
        return out


def target_primitives(props: TargetProperties, position: np.ndarray, orientation: np.ndarray,
                      planar: bool, namespaces: tuple[str, str, str],
                      color: tuple[float, float, float, float]) -> list[Primitive]:
    """Target box, grasp point r = r_t + R a (Eq. 9) and grasp axis (along R a, outward)."""
    R = quat_to_rot(np.asarray(orientation, float) / np.linalg.norm(orientation))
    ra = R @ props.grasp_point
    grasp = np.asarray(position, float) + ra
    n = float(np.linalg.norm(ra))
    axis = ra / n if n > 1e-9 else R[:, 0]
    ns_box, ns_point, ns_axis = namespaces
    return [target_box(ns_box, position, orientation, props.half_size, planar, color),
            Primitive(ns_point, 0, Shape.SPHERE, position=grasp, scale=np.full(3, GRASP_DIAMETER),
                      color=GRASP_COLOR),
            arrow(ns_axis, 0, grasp, grasp + GRASP_AXIS_LENGTH * axis, GRASP_COLOR)]


class PlanScene:
    """The planner's scene: predicted capture pose and planned end-effector path."""

    def __init__(self, scenario: Scenario, planar: bool) -> None:
        self.target_props = TargetProperties.from_scenario(scenario)
        self.planar = planar

    def build(self, grasp_position: np.ndarray | None, grasp_orientation: np.ndarray | None,
              planned_tip_path: np.ndarray | None) -> list[Primitive]:
        """``grasp_position`` and ``grasp_orientation`` (target attitude) predicted at t_f; the
        planned tip path (K, 2 or 3) in world."""
        out: list[Primitive] = []
        if grasp_position is not None and grasp_orientation is not None:
            R = quat_to_rot(np.asarray(grasp_orientation, float)
                            / np.linalg.norm(grasp_orientation))
            com = np.asarray(grasp_position, float) - R @ self.target_props.grasp_point
            out += target_primitives(self.target_props, com, grasp_orientation, self.planar,
                                     (NS_PREDICTED_TARGET, NS_PREDICTED_GRASP, NS_PREDICTED_AXIS),
                                     PREDICTED_COLOR)
        if planned_tip_path is not None and len(planned_tip_path) >= 2:
            path = np.asarray(planned_tip_path, float)
            if path.shape[1] == 2:
                path = np.c_[path, np.zeros(len(path))]
            out.append(Primitive(NS_PLANNED_PATH, 0, Shape.LINE_STRIP,
                                 scale=np.array([LINE_WIDTH, 0, 0]), color=PLAN_PATH_COLOR,
                                 points=path[:, :3]))
        return out


__all__ = ["Shape", "Primitive", "RobotKinematics", "TruthScene", "PlanScene", "TipTrail",
           "target_primitives", "quaternion_between", "segment_cylinder", "TRUTH_NAMESPACES",
           "PLAN_NAMESPACES", "TRUTH_PREFIX", "PLAN_PREFIX", "NS_BASE", "NS_LINKS", "NS_SKELETON",
           "NS_JOINTS", "NS_END_EFFECTOR",
           "NS_TARGET", "NS_GRASP_POINT", "NS_GRASP_AXIS", "NS_TIP_TRAIL", "NS_PREDICTED_TARGET",
           "NS_PREDICTED_GRASP", "NS_PREDICTED_AXIS", "NS_PLANNED_PATH"]
