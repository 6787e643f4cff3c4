"""Robots: a pinocchio model, its collision geometry and its control points.

A :class:`Robot` is immutable once built. It owns

* ``model``: the (reduced) pinocchio model that is planned (locked joints removed),
* ``collision_model``: the exact collision geometry (meshes as given by the URDF), used by
  :func:`apf3d.collision.validate.validate_path`,
* ``distance_shapes``: one convex shape per collision object (convex hull of a mesh, or the
  primitive itself), used by the planner's distance queries,
* ``self_pairs``: robot-robot geometry pairs that may collide (SRDF ``disable_collisions`` removed),
* the paper's control points (joint origins, link midpoints, end effector) as
  :class:`ControlPoint` values.

Robots come from example-robot-data (``Robot.from_example``), any URDF (``Robot.from_urdf``) or an
existing pinocchio model (``Robot.from_pinocchio``). apf3d reads example-robot-data's files
directly (the 6.x wheels ship URDF/SRDF/meshes but no Python module), so no loader package and no
network access is needed.
"""

from __future__ import annotations

import math
import os
import sys
import sysconfig
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin

from apf3d.exceptions import FrameNotFound, InvalidParameter, RobotNotFound
from apf3d.geometry import shapes

EXAMPLE_ROBOTS = ("panda", "ur5", "planar3")

#: Link lengths (m) of the built-in planar arm. The base sits at the origin, the three joints
#: rotate about z, so the reach is 2.5 m and every goal of the paper's section IV is reachable.
PLANAR3_LINK_LENGTHS = (1.0, 1.0, 0.5)
#: Radius (m) of the planar arm's capsule links.
PLANAR3_LINK_RADIUS = 0.03
#: Joint values may leave the limits by this much (rad or m) (rounding of the files' numbers).
LIMIT_TOLERANCE = 1e-9


@dataclass(frozen=True)
class ControlPoint:
    """A point rigidly attached to a joint.

    Attributes:
        name: human-readable name (``"panda_joint3"``, ``"mid:panda_joint3"``, ``"ee"``).
        joint: index of the parent joint in ``Robot.model``.
        offset: position (m) of the point in the parent joint frame.
    """

    name: str
    joint: int
    offset: np.ndarray


@dataclass(frozen=True, eq=False)
class Robot:
    """A robot arm ready for planning. Build it with one of the ``from_*`` constructors."""

    name: str
    model: pin.Model
    collision_model: pin.GeometryModel
    visual_model: pin.GeometryModel
    distance_shapes: tuple[coal.CollisionGeometry, ...]
    self_pairs: tuple[tuple[int, int], ...]
    end_effector: str
    q0: np.ndarray
    control_points: tuple[ControlPoint, ...]
    link_names: tuple[str, ...] = field(default=())

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_example(
        cls, name: str, locked_joints: Mapping[str, float] | None = None
    ) -> Robot:
        """Load a robot shipped with apf3d's dependencies, offline.

        Args:
            name: ``"panda"`` (7 DoF, fingers locked at 0.04 m unless ``locked_joints`` says
                otherwise), ``"ur5"`` (6 DoF) or ``"planar3"`` (the paper's planar 3-DoF arm).
            locked_joints: joint name -> value (m or rad) of joints held fixed.
        """
        if not isinstance(name, str):
            raise InvalidParameter(f"a robot name must be a string, got {name!r}; valid names: "
                                   f"{', '.join(EXAMPLE_ROBOTS)}")
        if name == "planar3":
            if locked_joints:
                raise InvalidParameter("planar3 has no joints to lock")
            return _build_planar3()
        if name not in _EXAMPLES:
            raise RobotNotFound(
                f"unknown robot {name!r}; valid names: {', '.join(EXAMPLE_ROBOTS)}"
            )
        spec = _EXAMPLES[name]
        share = find_example_robot_data()
        locked = dict(spec["locked"])
        locked.update(locked_joints or {})
        robots = share / "example-robot-data" / "robots"
        return cls.from_urdf(
            robots / spec["urdf"],
            srdf=robots / spec["srdf"],
            package_dirs=[share],
            locked_joints=locked,
            end_effector=spec["ee"],
            q0=spec.get("q0"),
            name=name,
        )

    @classmethod
    def from_urdf(
        cls,
        urdf: str | os.PathLike[str],
        srdf: str | os.PathLike[str] | None = None,
        package_dirs: Sequence[str | os.PathLike[str]] = (),
        locked_joints: Mapping[str, float] | None = None,
        end_effector: str | None = None,
        q0: Sequence[float] | Mapping[str, float] | None = None,
        name: str | None = None,
    ) -> Robot:
        """Load any fixed-base arm from a URDF (and optionally its SRDF).

        Args:
            urdf: path of the URDF file.
            srdf: path of the SRDF; gives the self-collision pairs to ignore and a default ``q0``.
            package_dirs: folders that ``package://`` mesh URIs resolve against.
            locked_joints: joint name -> value of joints held fixed (removed from the model).
            end_effector: frame whose origin is the end effector (default: the last frame).
            q0: default configuration of the planned joints (default: SRDF ``default`` state,
                else the middle of the joint limits).
            name: robot name (default: the URDF's robot name).
        """
        urdf = Path(urdf)
        if not urdf.is_file():
            raise InvalidParameter(f"URDF file not found: {urdf}")
        try:
            model, col, vis = pin.buildModelsFromUrdf(
                str(urdf), package_dirs=[str(p) for p in package_dirs]
            )
        except (RuntimeError, ValueError, OSError) as exc:
            raise InvalidParameter(f"cannot load URDF {urdf}: {exc}") from exc
        srdf_text = Path(srdf).read_text() if srdf is not None else None
        if q0 is None and srdf_text is not None:
            q0 = _srdf_default_state(srdf_text)
        return cls.from_pinocchio(
            model,
            col,
            vis,
            srdf=srdf_text,
            locked_joints=locked_joints,
            end_effector=end_effector,
            q0=q0,
            name=name or model.name,
        )

    @classmethod
    def from_pinocchio(
        cls,
        model: pin.Model,
        collision_model: pin.GeometryModel,
        visual_model: pin.GeometryModel | None = None,
        *,
        srdf: str | None = None,
        locked_joints: Mapping[str, float] | None = None,
        end_effector: str | None = None,
        q0: Sequence[float] | Mapping[str, float] | np.ndarray | None = None,
        name: str | None = None,
    ) -> Robot:
        """Wrap an existing pinocchio model; the caller's objects are copied, never modified.

        Args:
            model: a fixed-base model with revolute/prismatic joints (``nq == nv``).
            collision_model: its collision geometry.
            visual_model: its visual geometry (default: the collision geometry).
            srdf: SRDF *text* whose ``disable_collisions`` entries remove self-collision pairs.
            locked_joints: joint name -> value of joints held fixed.
            end_effector: name of the end-effector frame (default: the last frame).
            q0: default configuration of the planned joints (default: middle of the limits).
            name: robot name.
        """
        model, col, vis, _ = _lock_joints(
            pin.Model(model), pin.GeometryModel(collision_model),
            pin.GeometryModel(visual_model if visual_model is not None else collision_model),
            locked_joints or {},
        )
        if model.nq != model.nv:
            raise InvalidParameter(
                f"only joints with nq == nv are supported (got nq={model.nq}, nv={model.nv})"
            )
        ee = end_effector or model.frames[len(model.frames) - 1].name
        if not model.existFrame(ee):
            names = ", ".join(f.name for f in model.frames)
            raise FrameNotFound(f"end-effector frame {ee!r} not in the model; frames: {names}")
        q0_arr = _default_q0(model, q0)
        disabled = _srdf_disabled_pairs(srdf) if srdf else set()
        link_names = tuple(_link_name(model, g) for g in col.geometryObjects)
        return cls(
            name=name or model.name,
            model=model,
            collision_model=col,
            visual_model=vis,
            distance_shapes=tuple(shapes.convex(g.geometry) for g in col.geometryObjects),
            self_pairs=_self_pairs(model, col, link_names, disabled, use_adjacency=not srdf),
            end_effector=ee,
            q0=q0_arr,
            control_points=_paper_control_points(model, ee),
            link_names=link_names,
        )

    # ------------------------------------------------------------------ cheap lookups
    @property
    def nq(self) -> int:
        """Number of planned joints."""
        return int(self.model.nq)

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Names of the planned joints, in the order of ``q``."""
        return tuple(self.model.names[j] for j in range(1, self.model.njoints))

    @property
    def lower(self) -> np.ndarray:
        """Lower joint limits (rad or m)."""
        return np.array(self.model.lowerPositionLimit, dtype=float)

    @property
    def upper(self) -> np.ndarray:
        """Upper joint limits (rad or m)."""
        return np.array(self.model.upperPositionLimit, dtype=float)

    @property
    def velocity_limit(self) -> np.ndarray:
        """Joint velocity limits from the URDF (rad/s or m/s)."""
        return np.array(self.model.velocityLimit, dtype=float)

    @property
    def end_effector_id(self) -> int:
        """Frame index of the end effector."""
        return int(self.model.getFrameId(self.end_effector))

    def end_effector_position(self, q: np.ndarray) -> np.ndarray:
        """World position (m) of the end effector at configuration ``q``."""
        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, np.asarray(q, dtype=float))
        return np.array(data.oMf[self.end_effector_id].translation)

    def link_capsules(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World capsules (ends a (S, 3), b (S, 3), radii (S,)) that contain the links at ``q``:
        one per collision object, around its convex shape
        (:func:`apf3d.geometry.shapes.bounding_capsule`, computed once per robot). The
        self-filter of depth images removes the points inside them (plus a margin)."""
        local = _LOCAL_CAPSULES.get(id(self))
        if local is None or local[0] is not self:
            rows = [(obj.parentJoint, obj.placement, shapes.bounding_capsule(shape))
                    for obj, shape in zip(self.collision_model.geometryObjects,
                                          self.distance_shapes, strict=True)]
            local = _LOCAL_CAPSULES[id(self)] = (self, rows)
        data = self.model.createData()
        pin.forwardKinematics(self.model, data, np.asarray(q, dtype=float))
        a, b, r = [], [], []
        for joint, placement, (ca, cb, radius) in local[1]:
            pose = data.oMi[joint] * placement
            a.append(pose.act(np.asarray(ca, dtype=float)))
            b.append(pose.act(np.asarray(cb, dtype=float)))
            r.append(radius)
        return np.array(a).reshape(-1, 3), np.array(b).reshape(-1, 3), np.array(r)

    def check_configuration(self, q: object, what: str = "q") -> np.ndarray:
        """Return ``q`` as a float array after checking its length, finiteness and limits.

        Raises:
            InvalidParameter: ``q`` is not numbers of the right shape, or outside the limits.
        """
        if isinstance(q, str | bytes | Mapping):  # np.asarray("1.5", dtype=float) is 1.5
            raise InvalidParameter(f"{what} must be {self.nq} numbers, got {q!r}")
        try:
            arr = np.asarray(q, dtype=float)
        except (TypeError, ValueError, OverflowError) as exc:
            raise InvalidParameter(f"{what} must be {self.nq} numbers, got {q!r}") from exc
        if arr.shape != (self.nq,):
            raise InvalidParameter(
                f"{what} must have shape ({self.nq},) for {self.name} "
                f"(joints {', '.join(self.joint_names)}), got shape {arr.shape}"
            )
        if not np.all(np.isfinite(arr)):
            raise InvalidParameter(f"{what} has non-finite values: {arr.tolist()}")
        outside = self.first_outside_limits(arr)
        if outside is not None:
            (j,) = outside
            raise InvalidParameter(f"{what}: {self.outside_limits_message(j, arr[j])}")
        return arr

    def first_outside_limits(self, q: np.ndarray) -> tuple[int, ...] | None:
        """Index of the first value outside the joint limits (by more than
        :data:`LIMIT_TOLERANCE`), or None: ``(j,)`` for a configuration (nq,), ``(row, j)`` for a
        path (N, nq) (rows first). ``q`` holds finite numbers of the right shape."""
        arr = np.asarray(q, dtype=float)
        outside = (arr < self.lower - LIMIT_TOLERANCE) | (arr > self.upper + LIMIT_TOLERANCE)
        hits = np.argwhere(outside)
        return tuple(int(k) for k in hits[0]) if len(hits) else None

    def outside_limits_message(self, j: int, value: float) -> str:
        """``"joint NAME = VALUE is outside its limits [LOWER, UPPER]"`` for joint ``j``."""
        return (f"joint {self.joint_names[j]} = {value:.6g} is outside its limits "
                f"[{self.lower[j]:.6g}, {self.upper[j]:.6g}]")


#: Local bounding capsules of :meth:`Robot.link_capsules`, by robot id (the robot kept with them).
_LOCAL_CAPSULES: dict[int, tuple[Robot, list]] = {}


# ---------------------------------------------------------------------- example-robot-data
_EXAMPLES: dict[str, dict] = {
    "panda": {
        "urdf": "panda_description/urdf/panda.urdf",
        "srdf": "panda_description/srdf/panda.srdf",
        "locked": {"panda_finger_joint1": 0.04, "panda_finger_joint2": 0.04},
        "ee": "panda_hand_tcp",
    },
    "ur5": {
        "urdf": "ur_description/urdf/ur5_robot.urdf",
        "srdf": "ur_description/srdf/ur5.srdf",
        "locked": {},
        "ee": "tool0",
        # The UR5 SRDF has no default state: a common "ready" pose, elbow up.
        "q0": [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0],
    },
}


def find_example_robot_data() -> Path:
    """Return the ``share`` folder that holds ``example-robot-data/robots``.

    Raises:
        RobotNotFound: example-robot-data is not installed.
    """
    candidates = [sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"], *sys.path]
    for base in candidates:
        share = Path(base) / "cmeel.prefix" / "share"
        if (share / "example-robot-data" / "robots").is_dir():
            return share
    raise RobotNotFound(
        "example-robot-data is not installed (pip install example-robot-data); "
        "searched cmeel.prefix/share in site-packages"
    )


def _srdf_default_state(srdf_text: str) -> dict[str, float] | None:
    """Joint values of the SRDF ``group_state`` named ``default`` (or the first one)."""
    root = ET.fromstring(srdf_text)
    states = root.findall("group_state")
    chosen = next((s for s in states if s.get("name") == "default"), states[0] if states else None)
    if chosen is None:
        return None
    return {str(j.get("name")): float(j.get("value", "0")) for j in chosen.findall("joint")}


def _srdf_disabled_pairs(srdf_text: str) -> set[frozenset[str]]:
    """Link pairs listed in the SRDF's ``disable_collisions`` entries."""
    root = ET.fromstring(srdf_text)
    return {
        frozenset((d.get("link1", ""), d.get("link2", "")))
        for d in root.findall("disable_collisions")
    }


# ---------------------------------------------------------------------- model preparation
def _lock_joints(
    model: pin.Model,
    col: pin.GeometryModel,
    vis: pin.GeometryModel,
    locked: Mapping[str, float],
) -> tuple[pin.Model, pin.GeometryModel, pin.GeometryModel, np.ndarray]:
    """Remove the locked joints; returns the reduced model, geometries and the full ``q_ref``.

    A locked value may lie outside the joint's limits by up to their span (MotionBenchMaker opens
    the Panda fingers to 0.065 m, past the URDF's 0.04 m), not further: a finger 5 m from the
    hand, or at 1e300 m where coal's bounding volumes break down, is an InvalidParameter.
    """
    q_ref = pin.neutral(model)
    ids = []
    for jname, value in locked.items():
        if not model.existJointName(jname):
            names = ", ".join(model.names[1:])
            raise FrameNotFound(f"locked joint {jname!r} not in the model; joints: {names}")
        raw = value
        try:
            if isinstance(raw, bool | str | bytes):
                raise TypeError
            value = float(raw)
        except (TypeError, ValueError, OverflowError) as exc:
            raise InvalidParameter(f"locked joint {jname!r}: value must be a number, "
                                   f"got {raw!r}") from exc
        if not np.isfinite(value):
            raise InvalidParameter(f"locked joint {jname!r}: value {value} is not finite")
        jid = model.getJointId(jname)
        if model.joints[jid].nq != 1:
            raise InvalidParameter(f"locked joint {jname!r}: only 1-DoF joints can be locked")
        idx = model.joints[jid].idx_q
        lower, upper = float(model.lowerPositionLimit[idx]), float(model.upperPositionLimit[idx])
        slack = upper - lower if math.isfinite(upper - lower) else 0.0
        if not lower - slack - 1e-9 <= value <= upper + slack + 1e-9:
            raise InvalidParameter(
                f"locked joint {jname!r} = {value:.6g} is outside its limits [{lower:.6g}, "
                f"{upper:.6g}] by more than their span (allowed: [{lower - slack:.6g}, "
                f"{upper + slack:.6g}])")
        q_ref[idx] = value
        ids.append(jid)
    if not ids:
        return model, col, vis, q_ref
    reduced, (col_r, vis_r) = pin.buildReducedModel(model, [col, vis], ids, q_ref)
    return reduced, col_r, vis_r, q_ref


def _default_q0(
    model: pin.Model, q0: Sequence[float] | Mapping[str, float] | np.ndarray | None
) -> np.ndarray:
    """``q0`` of the planned joints: given values (array, or joint name -> value), else zero
    clipped into the limits."""
    base = np.clip(np.zeros(model.nq), model.lowerPositionLimit, model.upperPositionLimit)
    if q0 is None:
        return base
    if isinstance(q0, Mapping):
        for jname, value in q0.items():
            if model.existJointName(jname):
                base[model.joints[model.getJointId(jname)].idx_q] = float(value)
        return base
    arr = np.asarray(q0, dtype=float)
    if arr.shape != (model.nq,):
        raise InvalidParameter(f"q0 must have shape ({model.nq},), got {arr.shape}")
    return arr


def _link_name(model: pin.Model, geom: pin.GeometryObject) -> str:
    """The link a collision object belongs to (its parent frame's name)."""
    return str(model.frames[geom.parentFrame].name)


def _self_pairs(
    model: pin.Model,
    col: pin.GeometryModel,
    link_names: Sequence[str],
    disabled: set[frozenset[str]],
    use_adjacency: bool,
) -> tuple[tuple[int, int], ...]:
    """Robot-robot pairs to check: different joints, not SRDF-disabled, not adjacent w/o SRDF."""
    pairs = []
    objs = col.geometryObjects
    for i in range(len(objs)):
        for j in range(i + 1, len(objs)):
            ji, jj = objs[i].parentJoint, objs[j].parentJoint
            if ji == jj:
                continue
            if frozenset((link_names[i], link_names[j])) in disabled:
                continue
            if use_adjacency and (model.parents[ji] == jj or model.parents[jj] == ji):
                continue
            pairs.append((i, j))
    return tuple(pairs)


def _paper_control_points(model: pin.Model, ee: str) -> tuple[ControlPoint, ...]:
    """The paper's control points: every joint origin, every link midpoint, the end effector."""
    points = []
    fid = model.getFrameId(ee)
    ee_frame = model.frames[fid]
    for j in range(1, model.njoints):
        points.append(ControlPoint(model.names[j], j, np.zeros(3)))
        children = [c for c in range(1, model.njoints) if model.parents[c] == j]
        if children:
            tip = np.array(model.jointPlacements[children[0]].translation)
        elif ee_frame.parentJoint == j:
            tip = np.array(ee_frame.placement.translation)
        else:
            continue
        points.append(ControlPoint(f"mid:{model.names[j]}", j, 0.5 * tip))
    ee_offset = np.array(ee_frame.placement.translation)
    points.append(ControlPoint("ee", int(ee_frame.parentJoint), ee_offset))
    return tuple(points)


# ---------------------------------------------------------------------- planar 3-DoF arm
def _build_planar3() -> Robot:
    """The paper's planar arm: three revolute joints about z, capsule links in the z=0 plane."""
    model = pin.Model()
    model.name = "planar3"
    col = pin.GeometryModel()
    parent = 0
    placement = pin.SE3.Identity()
    lengths = PLANAR3_LINK_LENGTHS
    rot_x_to_z = pin.SE3(pin.utils.rotate("y", np.pi / 2), np.zeros(3))
    for k, length in enumerate(lengths):
        jid = model.addJoint(
            parent, pin.JointModelRZ(), placement, f"joint{k + 1}",
            max_effort=np.array([10.0]), max_velocity=np.array([2.0]),
            min_config=np.array([-np.pi]), max_config=np.array([np.pi]),
        )
        body = pin.SE3(rot_x_to_z.rotation, np.array([0.5 * length, 0.0, 0.0]))
        inertia = pin.Inertia.FromCylinder(1.0, 0.03, length)
        model.appendBodyToJoint(jid, inertia, pin.SE3.Identity())
        fid = model.addFrame(pin.Frame(f"link{k + 1}", jid, pin.SE3.Identity(), pin.FrameType.BODY))
        capsule = shapes.make_shape("capsule", radius=PLANAR3_LINK_RADIUS, length=length)
        col.addGeometryObject(pin.GeometryObject(f"link{k + 1}_0", jid, fid, body, capsule))
        parent = jid
        placement = pin.SE3(np.eye(3), np.array([length, 0.0, 0.0]))
    model.addFrame(pin.Frame("ee", parent, placement, pin.FrameType.OP_FRAME))
    for g in col.geometryObjects:
        g.meshColor = np.array([0.9, 0.5, 0.1, 1.0])
    return Robot.from_pinocchio(model, col, col, end_effector="ee", q0=np.zeros(3), name="planar3")
