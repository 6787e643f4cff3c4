"""Robots: a pinocchio model, its collision geometry and its control points.

A :class:`Robot` is immutable once built. It owns

* ``model``: the (reduced) pinocchio model that is planned (locked joints removed),
* ``collision_model``: the exact collision geometry (meshes as given by the URDF), used by
  :func:`apf3d.collision.validate.validate_path`; a URDF's meshes are parsed on first use (most
  of a load is pinocchio/coal parsing them and building their BVHs, which the planner never
  needs),
* ``geometry_model``: the same collision objects (frames, placements) as the planner sees them,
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

import functools
import hashlib
import math
import os
import sys
import sysconfig
import threading
import xml.etree.ElementTree as ET
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin

from apf3d.exceptions import FrameNotFound, InvalidParameter, RobotNotFound
from apf3d.geometry import hullcache, shapes

#: Link lengths (m) of the built-in planar arm. The base sits at the origin, the three joints
#: rotate about z, so the reach is 2.5 m and every goal of the paper's section IV is reachable.
PLANAR3_LINK_LENGTHS = (1.0, 1.0, 0.5)
#: Radius (m) of the planar arm's capsule links.
PLANAR3_LINK_RADIUS = 0.03
#: Joint values may leave the limits by this much (rad or m) (rounding of the files' numbers).
LIMIT_TOLERANCE = 1e-9
#: Random configurations (seeded) of the computed self-collision pairs, the seed, and the share
#: of them in which a pair of exact collision geometries (meshes as BVHs, not their hulls) must
#: collide to count as always in collision (MoveIt's rule).
SELF_PAIR_SAMPLES = 1000
SELF_PAIR_SEED = 0
ALWAYS_COLLIDING_SHARE = 0.95
#: A computed pair whose exact geometries collide in fewer than this share of the samples in
#: which its HULLS collide is a hull artefact: the planner's hulls (which contain the meshes)
#: overlap where the meshes are apart, and their repulsion holds the arm where nothing is near.
#: The planner ignores such a pair (``Robot.planner_pairs``); validation still checks it on the
#: exact meshes (``Robot.self_pairs``), so a path through a real contact is never a success.
HULL_ARTEFACT_SHARE = 0.1
#: Version of the computed self-collision pairs' rule; part of their cache key.
SELF_PAIR_VERSION = 2
#: Limits (rad) given to a URDF ``continuous`` joint that has none: it is planned as revolute.
CONTINUOUS_LIMITS = (-math.pi, math.pi)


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
    #: The collision objects' frames and placements, as the planner sees them: when the exact
    #: meshes are loaded lazily its mesh objects hold their convex hulls, else it is the exact
    #: collision geometry itself.
    geometry_model: pin.GeometryModel
    distance_shapes: tuple[coal.CollisionGeometry, ...]
    #: Pairs validation checks on the exact geometry.
    self_pairs: tuple[tuple[int, int], ...]
    end_effector: str
    q0: np.ndarray
    control_points: tuple[ControlPoint, ...]
    link_names: tuple[str, ...] = field(default=())
    #: ``"srdf"`` (the SRDF's ``disable_collisions``) or ``"computed"`` (see :func:`self_pairs`).
    self_pairs_source: str = "computed"
    #: The visual geometry, or a function that loads it (the visual meshes are only drawn, and
    #: loading them can take longer than the rest of the robot: they are read on first use).
    visual_source: pin.GeometryModel | Callable[[], pin.GeometryModel] | None = field(
        default=None, repr=False)
    #: A function that returns the exact collision geometry (memoised), or None when
    #: ``geometry_model`` is it.
    collision_source: Callable[[], pin.GeometryModel] | None = field(default=None, repr=False)
    #: Pairs the planner repels (``self_pairs`` without the hull artefacts of
    #: :func:`computed_self_pairs`); None: ``self_pairs``.
    planner_self_pairs: tuple[tuple[int, int], ...] | None = None

    @property
    def planner_pairs(self) -> tuple[tuple[int, int], ...]:
        """The self-collision pairs the planner keeps apart (a subset of ``self_pairs``)."""
        return self.self_pairs if self.planner_self_pairs is None else self.planner_self_pairs

    @property
    def collision_model(self) -> pin.GeometryModel:
        """The exact collision geometry (meshes as BVHs), used by validation and the viewer: for
        a URDF's meshes, parsed on first use (the planner only needs the cached hulls)."""
        source = self.collision_source
        return self.geometry_model if source is None else source()

    @property
    def visual_model(self) -> pin.GeometryModel:
        """The visual geometry (loaded on first use; the collision geometry if there is none)."""
        source = self.visual_source
        if source is None:
            return self.collision_model
        if not isinstance(source, pin.GeometryModel):
            source = source()
            object.__setattr__(self, "visual_source", source)  # memoised, same value
        return source

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_example(
        cls, name: str, locked_joints: Mapping[str, float] | None = None
    ) -> Robot:
        """Load a robot shipped with apf3d's dependencies, offline.

        Args:
            name: one of :data:`EXAMPLE_ROBOTS`: an example-robot-data arm (``"panda"``: 7 DoF,
                fingers locked at 0.04 m; ``"baxter"``: its right arm, the rest locked; ...; see
                the README's table) or ``"planar3"`` (the paper's planar 3-DoF arm).
            locked_joints: joint name -> value (m or rad) of joints held fixed.

        Raises:
            RobotNotFound: an unknown name (the message lists the valid ones).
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
        locked = dict(spec.get("locked", {}))
        locked.update(locked_joints or {})
        robots = share / "example-robot-data" / "robots"
        return cls.from_urdf(
            robots / spec["urdf"],
            srdf=robots / spec["srdf"] if spec.get("srdf") else None,
            package_dirs=[share],
            locked_joints=locked,
            planned_joints=spec.get("planned"),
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
        planned_joints: Sequence[str] | None = None,
    ) -> Robot:
        """Load any fixed-base arm from a URDF (and optionally its SRDF).

        ``continuous`` joints are planned as revolute joints over their URDF limits, else
        :data:`CONTINUOUS_LIMITS`. A URDF without collision elements is checked with its visual
        geometry. The visual meshes are read on first use of ``visual_model``.

        Args:
            urdf: path of the URDF file.
            srdf: path of the SRDF; gives the self-collision pairs to ignore and a default ``q0``.
            package_dirs: folders that ``package://`` mesh URIs resolve against.
            locked_joints: joint name -> value of joints held fixed (removed from the model).
            end_effector: frame whose origin is the end effector (default: the last frame).
            q0: default configuration of the planned joints (default: SRDF ``default`` state,
                else the middle of the joint limits).
            name: robot name (default: the URDF's robot name).
            planned_joints: if given, the joints planned; every other joint is locked (at its
                ``locked_joints`` value, else 0 clipped into its limits).
        """
        urdf = Path(urdf)
        if not urdf.is_file():
            raise InvalidParameter(f"URDF file not found: {urdf}")
        dirs = [str(p) for p in package_dirs]
        try:
            model, col, xml, exact = _load_urdf(urdf, dirs)
            visual_loader = functools.partial(_load_visual, str(urdf), xml, tuple(dirs))
            visual = None
            collision_loader: _Lazy | None = exact
            if col.ngeoms == 0:
                col = visual = visual_loader()
                collision_loader = None
            elif not any(_placeholder_index(g.geometry) is not None for g in col.geometryObjects):
                col, collision_loader = exact(), None  # primitives only: nothing to defer
            else:
                _set_hulls(col, exact)
        except (RuntimeError, ValueError, OSError) as exc:
            raise InvalidParameter(f"cannot load URDF {urdf}: {exc}") from exc
        srdf_text = Path(srdf).read_text() if srdf is not None else None
        if q0 is None and srdf_text is not None:
            q0 = _srdf_default_state(srdf_text)
        return cls.from_pinocchio(
            model, col, visual, srdf=srdf_text, locked_joints=locked_joints,
            planned_joints=planned_joints, end_effector=end_effector, q0=q0,
            name=name or model.name, visual_loader=None if visual is not None else visual_loader,
            collision_loader=collision_loader,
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
        planned_joints: Sequence[str] | None = None,
        end_effector: str | None = None,
        q0: Sequence[float] | Mapping[str, float] | np.ndarray | None = None,
        name: str | None = None,
        visual_loader: Callable[[], pin.GeometryModel] | None = None,
        collision_loader: Callable[[], pin.GeometryModel] | None = None,
    ) -> Robot:
        """Wrap an existing pinocchio model; the caller's objects are copied, never modified.

        Args:
            model: a fixed-base model with revolute/prismatic joints (``nq == nv``).
            collision_model: its collision geometry.
            visual_model: its visual geometry (default: ``visual_loader``, else the collision
                geometry).
            srdf: SRDF *text* whose ``disable_collisions`` entries remove self-collision pairs
                (without such entries the pairs are computed, see :func:`computed_self_pairs`).
            locked_joints: joint name -> value of joints held fixed.
            planned_joints: if given, the joints planned; every other joint is locked.
            end_effector: name of the end-effector frame (default: the last frame).
            q0: default configuration of the planned joints (default: middle of the limits).
            name: robot name.
            visual_loader: returns the visual geometry of ``model``; called on first use.
            collision_loader: returns the exact collision geometry of ``model``, called on first
                use; ``collision_model`` then holds the same objects with their planner's convex
                shapes (hulls of the meshes), which are used as they are.
        """
        locked = _planned_locks(model, locked_joints or {}, planned_joints)
        full = pin.Model(model)
        model, col, vis, _ = _lock_joints(
            pin.Model(model), pin.GeometryModel(collision_model),
            pin.GeometryModel(visual_model if visual_model is not None else collision_model),
            locked,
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
        if collision_loader is None:
            convex = tuple(_distance_shape(g) for g in col.geometryObjects)
            exact: Callable[[], pin.GeometryModel] | None = None
        else:
            convex = tuple(g.geometry for g in col.geometryObjects)
            exact = _Lazy(functools.partial(_reduced_collision, full, collision_loader,
                                            dict(locked), col))
        planner_pairs = None
        if disabled:
            pairs = _self_pairs(model, col, link_names, disabled, use_adjacency=False)
        else:
            pairs, planner_pairs = computed_self_pairs(model, col, convex, q0_arr, exact)
        visual: pin.GeometryModel | Callable[[], pin.GeometryModel] | None = None
        if visual_model is not None:
            visual = vis
        elif visual_loader is not None:
            visual = functools.partial(_reduced_visual, full, visual_loader, dict(locked))
        return cls(
            name=name or model.name,
            model=model,
            geometry_model=col,
            distance_shapes=convex,
            self_pairs=pairs,
            end_effector=ee,
            q0=q0_arr,
            control_points=_paper_control_points(model, ee),
            link_names=link_names,
            self_pairs_source="srdf" if disabled else "computed",
            visual_source=visual,
            collision_source=exact,
            planner_self_pairs=planner_pairs,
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
        return frame_id(self.model, self.end_effector)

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
                    for obj, shape in zip(self.geometry_model.geometryObjects,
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
#: A common "ready" pose of the UR arms (their SRDFs have no default state), elbow up.
_UR_READY = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]

#: The example-robot-data arms: URDF and SRDF (paths under ``example-robot-data/robots``),
#: end-effector frame, locked joints (name -> value), ``planned`` joints (every other joint is
#: locked at 0 clipped into its limits) and ``q0`` (default: the SRDF's state, else 0 clipped).
_EXAMPLES: dict[str, dict] = {
    "panda": {
        "urdf": "panda_description/urdf/panda.urdf",
        "srdf": "panda_description/srdf/panda.srdf",
        "locked": {"panda_finger_joint1": 0.04, "panda_finger_joint2": 0.04},
        "ee": "panda_hand_tcp",
    },
    "ur3": {"urdf": "ur_description/urdf/ur3_robot.urdf", "ee": "tool0", "q0": _UR_READY},
    "ur5": {
        "urdf": "ur_description/urdf/ur5_robot.urdf",
        "srdf": "ur_description/srdf/ur5.srdf",
        "locked": {},
        "ee": "tool0",
        "q0": _UR_READY,
    },
    "ur10": {"urdf": "ur_description/urdf/ur10_robot.urdf", "ee": "tool0", "q0": _UR_READY},
    "xarm7": {"urdf": "xarm_description/urdf/xarm7.urdf",
              "srdf": "xarm_description/srdf/xarm7.srdf", "ee": "link_eef"},
    "z1": {"urdf": "z1_description/urdf/z1.urdf", "srdf": "z1_description/srdf/z1.srdf",
           "locked": {"jointGripper": 0.0}, "ee": "gripperStator"},
    "kinova": {"urdf": "kinova_description/robots/kinova.urdf",
               "srdf": "kinova_description/srdf/kinova.srdf", "ee": "j2s6s200_end_effector"},
    "so100": {"urdf": "so_arm_description/urdf/so100.urdf", "locked": {"gripper": 0.0},
              "ee": "gripper"},
    "so101": {"urdf": "so_arm_description/urdf/so101.urdf", "locked": {"gripper": 0.0},
              "ee": "gripper_frame_link"},
    "baxter": {"urdf": "baxter_description/urdf/baxter.urdf",
               "srdf": "baxter_description/srdf/baxter_manipulation.srdf",
               "planned": ("right_s0", "right_s1", "right_e0", "right_e1", "right_w0",
                           "right_w1", "right_w2"),
               "ee": "right_gripper"},
    "tiago": {"urdf": "tiago_description/robots/tiago.urdf", "locked": {"torso_lift_joint": 0.15},
              "planned": tuple(f"arm_{k}_joint" for k in range(1, 8)), "ee": "arm_tool_link"},
}

#: Names :meth:`Robot.from_example` knows.
EXAMPLE_ROBOTS = (*_EXAMPLES, "planar3")


def example_urdf(name: str) -> Path:
    """Path of the URDF of the example arm ``name`` (not ``planar3``, which has none).

    Raises:
        RobotNotFound: not an example-robot-data arm.
    """
    if name not in _EXAMPLES:
        raise RobotNotFound(f"unknown robot {name!r}; valid names: {', '.join(_EXAMPLES)}")
    return find_example_robot_data() / "example-robot-data" / "robots" / _EXAMPLES[name]["urdf"]


def frame_id(model: pin.Model, name: str) -> int:
    """Index of the frame ``name``; when several frames have it (a link and the fixed joint
    of the same name: the z1's ``gripperStator``), the link's (BODY) frame.

    Raises:
        FrameNotFound: no frame has that name.
    """
    ids = [i for i, f in enumerate(model.frames) if f.name == name]
    if not ids:
        names = ", ".join(f.name for f in model.frames)
        raise FrameNotFound(f"frame {name!r} not in the model; frames: {names}")
    body = [i for i in ids if model.frames[i].type == pin.FrameType.BODY]
    return (body or ids)[0]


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


# ---------------------------------------------------------------------- URDF loading
def _load_urdf(urdf: Path, dirs: list[str]
               ) -> tuple[pin.Model, pin.GeometryModel, str | None, _Lazy]:
    """The model of a URDF, its *planning* collision geometry (every collision mesh a
    placeholder box, see :func:`_placeholder_xml`), the rewritten XML (None when the file needs
    no rewriting: it has no ``continuous`` joint) and the exact collision geometry, loaded on
    first use (pinocchio/coal parsing the meshes and building their BVHs is most of a load)."""
    text = urdf.read_text()
    xml = _revolute_continuous(text)
    model = pin.buildModelFromUrdf(str(urdf)) if xml is None else pin.buildModelFromXML(xml)
    light_xml, mesh_refs = _placeholder_xml(xml if xml is not None else text)
    search = [*dirs, str(urdf.parent)]
    light = pin.buildGeomFromUrdfString(model, light_xml, pin.GeometryType.COLLISION,
                                        package_dirs=search)
    exact = _Lazy(functools.partial(_load_collision, str(urdf), xml, tuple(dirs)))
    for obj in light.geometryObjects:
        k = _placeholder_index(obj.geometry)
        if k is None or k >= len(mesh_refs):
            continue
        filename, scale = mesh_refs[k]
        obj.meshScale = scale
        obj.meshPath = _resolve_mesh(filename, search) or filename
    return model, light, xml, exact


def _load_collision(urdf: str, xml: str | None, dirs: tuple[str, ...]) -> pin.GeometryModel:
    """The exact collision geometry of the model :func:`_load_urdf` builds."""
    if xml is None:
        model = pin.buildModelFromUrdf(urdf)
        return pin.buildGeomFromUrdf(model, urdf, pin.GeometryType.COLLISION,
                                     package_dirs=list(dirs))
    model = pin.buildModelFromXML(xml)
    return pin.buildGeomFromUrdfString(model, xml, pin.GeometryType.COLLISION,
                                       package_dirs=[*dirs, str(Path(urdf).parent)])


#: Size (m) along y and z of the placeholder boxes of :func:`_placeholder_xml`; along x the box
#: is ``PLACEHOLDER_SIDE * (k + 1)`` for the k-th collision mesh of the file.
PLACEHOLDER_SIDE = 1.234567e-4


def _placeholder_xml(text: str) -> tuple[str, list[tuple[str, np.ndarray]]]:
    """The URDF with its k-th collision ``<mesh>`` replaced by a box whose x size encodes k, and
    the (filename, scale) of each replaced mesh: pinocchio builds the same geometry objects
    (names, frames, placements) from it without reading a mesh."""
    root = ET.fromstring(text)
    refs: list[tuple[str, np.ndarray]] = []
    for collision in root.iter("collision"):
        for geometry in collision.iter("geometry"):
            for mesh in list(geometry.findall("mesh")):
                scale = np.array([float(v) for v in mesh.get("scale", "1 1 1").split()])
                if scale.shape != (3,):
                    scale = np.full(3, float(scale.ravel()[0])) if scale.size else np.ones(3)
                refs.append((mesh.get("filename", ""), scale))
                geometry.remove(mesh)
                side = PLACEHOLDER_SIDE
                ET.SubElement(geometry, "box", {"size": f"{side * len(refs)!r} {side!r} {side!r}"})
    return ET.tostring(root, encoding="unicode"), refs


def _placeholder_index(shape: coal.CollisionGeometry) -> int | None:
    """k of a placeholder box of :func:`_placeholder_xml`, None for any other shape."""
    if not isinstance(shape, coal.Box):
        return None
    half = np.asarray(shape.halfSide, dtype=float)
    if not np.allclose(half[1:], PLACEHOLDER_SIDE / 2, rtol=1e-9, atol=0.0):
        return None
    k = 2.0 * half[0] / PLACEHOLDER_SIDE - 1.0
    return int(round(k)) if abs(k - round(k)) < 1e-6 else None


def _resolve_mesh(filename: str, search: Sequence[str]) -> str | None:
    """The file a URDF mesh URI names, as pinocchio resolves it (``package://`` and relative
    paths against ``search``), or None when it does not exist."""
    name = filename
    for prefix in ("package://", "file://"):
        if name.startswith(prefix):
            name = name[len(prefix):]
            break
    if filename.startswith("file://") or os.path.isabs(name):
        return name if os.path.isfile(name) else None
    for base in search:
        candidate = os.path.join(base, name)
        if os.path.isfile(candidate):
            return candidate
    return None


class _Lazy:
    """A value computed once, on first call (a lock keeps threads from computing it twice)."""

    def __init__(self, make: Callable[[], pin.GeometryModel]) -> None:
        self._make = make
        self._value: pin.GeometryModel | None = None
        self._lock = threading.Lock()

    def __call__(self) -> pin.GeometryModel:
        if self._value is None:
            with self._lock:
                if self._value is None:
                    self._value = self._make()
        return self._value

    @property
    def loaded(self) -> bool:
        """Whether the value has been computed."""
        return self._value is not None


def _load_visual(urdf: str, xml: str | None, dirs: tuple[str, ...]) -> pin.GeometryModel:
    """The visual geometry of the model :func:`_load_urdf` builds from the same arguments."""
    if xml is None:
        model = pin.buildModelFromUrdf(urdf)
        return pin.buildGeomFromUrdf(model, urdf, pin.GeometryType.VISUAL, package_dirs=list(dirs))
    model = pin.buildModelFromXML(xml)
    return pin.buildGeomFromUrdfString(model, xml, pin.GeometryType.VISUAL,
                                       package_dirs=[*dirs, str(Path(urdf).parent)])


def _revolute_continuous(text: str) -> str | None:
    """The URDF with its ``continuous`` joints made revolute (pinocchio gives those nq=2, nv=1,
    which the planner does not support): limits from the URDF, else :data:`CONTINUOUS_LIMITS`.
    None when the URDF has no continuous joint."""
    if 'continuous' not in text:
        return None
    root = ET.fromstring(text)
    joints = [j for j in root.iter("joint") if j.get("type") == "continuous"]
    if not joints:
        return None
    for joint in joints:
        joint.set("type", "revolute")
        limit = joint.find("limit")
        if limit is None:
            limit = ET.SubElement(joint, "limit", {"effort": "0", "velocity": repr(math.pi)})
        if limit.get("lower") is None or limit.get("upper") is None:
            limit.set("lower", repr(CONTINUOUS_LIMITS[0]))
            limit.set("upper", repr(CONTINUOUS_LIMITS[1]))
    return ET.tostring(root, encoding="unicode")


def _reduced_visual(model: pin.Model, loader: Callable[[], pin.GeometryModel],
                    locked: Mapping[str, float]) -> pin.GeometryModel:
    """The visual geometry of ``loader``, reduced like the collision geometry was."""
    vis = loader()
    return _lock_joints(pin.Model(model), vis, pin.GeometryModel(vis), locked)[1]


def _reduced_collision(model: pin.Model, loader: Callable[[], pin.GeometryModel],
                       locked: Mapping[str, float], planning: pin.GeometryModel
                       ) -> pin.GeometryModel:
    """The exact collision geometry of ``loader``, reduced like ``planning`` was; its objects
    must be ``planning``'s (names, joints, placements), else a RuntimeError."""
    exact = loader()
    col = _lock_joints(pin.Model(model), exact, pin.GeometryModel(exact), locked)[1]
    pairs = zip(col.geometryObjects, planning.geometryObjects, strict=False)
    if col.ngeoms != planning.ngeoms or any(
            a.name != b.name or a.parentJoint != b.parentJoint or
            not np.array_equal(a.placement.homogeneous, b.placement.homogeneous)
            for a, b in pairs):
        raise RuntimeError(f"the collision meshes of {model.name} do not match the geometry "
                           "loaded without them (a mesh file missing or changed?)")
    return col


def _set_hulls(light: pin.GeometryModel, exact: Callable[[], pin.GeometryModel]) -> None:
    """Give every placeholder object of ``light`` the planner's convex shape of its mesh, from
    the hull cache (the mesh itself, from ``exact``, only on a cache miss), and every other
    object its convex shape (:func:`_distance_shape`)."""
    for k, obj in enumerate(light.geometryObjects):
        if _placeholder_index(obj.geometry) is None:
            obj.geometry = _distance_shape(obj)
            continue
        mesh = functools.partial(lambda i: exact().geometryObjects[i].geometry, k)
        if os.path.isfile(obj.meshPath):
            obj.geometry = hullcache.cached_hull(mesh, obj.meshPath, np.asarray(obj.meshScale))
        else:
            obj.geometry = _distance_shape(exact().geometryObjects[k])


def _planned_locks(model: pin.Model, locked: Mapping[str, float],
                   planned: Sequence[str] | None) -> dict[str, float]:
    """``locked``, plus every joint not in ``planned`` (when given) at 0 clipped into its
    limits."""
    out = dict(locked)
    if planned is None:
        return out
    names = list(model.names[1:])
    for jname in planned:
        if jname not in names:
            raise FrameNotFound(f"planned joint {jname!r} not in the model; joints: "
                                f"{', '.join(names)}")
    for jid, jname in enumerate(names, start=1):
        if jname in planned or jname in out or model.joints[jid].nq != 1:
            continue
        idx = model.joints[jid].idx_q
        out[jname] = float(np.clip(0.0, model.lowerPositionLimit[idx],
                                   model.upperPositionLimit[idx]))
    return out


def _distance_shape(geom: pin.GeometryObject) -> coal.CollisionGeometry:
    """The planner's convex shape of a collision object: the hull of a mesh file comes from the
    on-disk cache (:mod:`apf3d.geometry.hullcache`)."""
    path = str(getattr(geom, "meshPath", ""))
    if isinstance(geom.geometry, coal.BVHModelBase) and os.path.isfile(path):
        return hullcache.cached_hull(geom.geometry, path, np.asarray(geom.meshScale))
    return shapes.convex(geom.geometry)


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
    clashes = _rename_clashing(model, ids)
    reduced, (col_r, vis_r) = pin.buildReducedModel(model, [col, vis], ids, q_ref)
    for frame in reduced.frames:
        frame.name = clashes.get(frame.name, frame.name)
    return reduced, col_r, vis_r, q_ref


def _rename_clashing(model: pin.Model, ids: Sequence[int]) -> dict[str, str]:
    """Give the locked joints that share their name with another frame (the so100's joint and
    link ``gripper``) a temporary name, which pinocchio's reduction needs to tell the two apart;
    returns temporary name -> name."""
    out = {}
    for jid in ids:
        name = model.names[jid]
        if sum(f.name == name for f in model.frames) < 2:
            continue
        temp = f"{name}#locked"
        model.names[jid] = temp
        for frame in model.frames:
            if frame.name == name and frame.type == pin.FrameType.JOINT:
                frame.name = temp
        out[temp] = name
    return out


def _default_q0(
    model: pin.Model, q0: Sequence[float] | Mapping[str, float] | np.ndarray | None
) -> np.ndarray:
    """``q0`` of the planned joints: given values (array, or joint name -> value, clipped into
    the limits), else zero clipped into the limits."""
    base = np.clip(np.zeros(model.nq), model.lowerPositionLimit, model.upperPositionLimit)
    if q0 is None:
        return base
    if isinstance(q0, Mapping):  # an SRDF state, clipped (the kinova's is outside its limits)
        for jname, value in q0.items():
            if model.existJointName(jname):
                base[model.joints[model.getJointId(jname)].idx_q] = float(value)
        return np.clip(base, model.lowerPositionLimit, model.upperPositionLimit)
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


def computed_self_pairs(
    model: pin.Model, col: pin.GeometryModel, convex: Sequence[coal.CollisionGeometry],
    q0: np.ndarray, exact: Callable[[], pin.GeometryModel] | None = None,
) -> tuple[tuple[tuple[int, int], ...], tuple[tuple[int, int], ...]]:
    """Self-collision pairs of a robot without SRDF ``disable_collisions``, by MoveIt's rules
    applied to the EXACT collision geometry (``exact()``, else ``col``: meshes as BVHs, not the
    planner's hulls, which overlap where the meshes never touch): pairs of collision objects on
    different, non-adjacent joints that are apart at ``q0`` ("default"), and collide in some but
    fewer than :data:`ALWAYS_COLLIDING_SHARE` of :data:`SELF_PAIR_SAMPLES` random configurations
    (seed :data:`SELF_PAIR_SEED`, uniform in the limits; "always" and "never").

    Returns:
        ``(checked, planned)``: the pairs validation checks, and those the planner repels (the
        checked pairs without the hull artefacts of :data:`HULL_ARTEFACT_SHARE`). Cached on
        disk, keyed by the model's joints, limits, geometry, mesh files' contents, ``q0`` and
        :data:`SELF_PAIR_VERSION`: a cached load never reads the meshes.
    """
    link_names = [_link_name(model, g) for g in col.geometryObjects]
    candidates = _self_pairs(model, col, link_names, set(), use_adjacency=True)
    if not candidates:
        return candidates, candidates
    key = _pairs_key(model, col, convex, q0)
    cached = hullcache.load_array("self_pairs", key)
    if cached is not None and cached.ndim == 2 and cached.shape[1] == 3 and \
            set(map(tuple, cached[:, :2].tolist())) <= set(candidates):
        return _pair_tuples(cached[:, :2]), _pair_tuples(cached[cached[:, 2] == 1, :2])
    geometry = tuple(g.geometry for g in (exact() if exact is not None else col).geometryObjects)
    pairs = np.array(candidates, dtype=np.int64)
    pairs = pairs[~_colliding(model, col, convex, pairs, q0, geometry)[1]]
    rng = np.random.default_rng(SELF_PAIR_SEED)
    lower = np.maximum(model.lowerPositionLimit, -math.pi)
    upper = np.minimum(model.upperPositionLimit, math.pi)
    hull_hits, hits = np.zeros(len(pairs)), np.zeros(len(pairs))
    for q in rng.uniform(lower, upper, size=(SELF_PAIR_SAMPLES, model.nq)):
        hull, mesh = _colliding(model, col, convex, pairs, q, geometry)
        hull_hits += hull
        hits += mesh
    keep = (hits > 0) & (hits < ALWAYS_COLLIDING_SHARE * SELF_PAIR_SAMPLES)
    planned = hits >= HULL_ARTEFACT_SHARE * hull_hits
    table = np.column_stack([pairs, planned]).astype(np.int64)[keep]
    hullcache.store_array("self_pairs", key, table.reshape(-1, 3))
    return _pair_tuples(table[:, :2]), _pair_tuples(table[table[:, 2] == 1, :2])


def _pair_tuples(pairs: np.ndarray) -> tuple[tuple[int, int], ...]:
    return tuple((int(a), int(b)) for a, b in np.asarray(pairs).reshape(-1, 2))


def _pairs_key(model: pin.Model, col: pin.GeometryModel,
               convex: Sequence[coal.CollisionGeometry], q0: np.ndarray) -> str:
    """SHA-256 of what the computed self-collision pairs depend on (a mesh by its file's
    content hash, :func:`apf3d.geometry.hullcache.hull_key`)."""
    digest = hashlib.sha256(f"self-pairs-v{SELF_PAIR_VERSION}-{SELF_PAIR_SAMPLES}-"
                            f"{SELF_PAIR_SEED}-{ALWAYS_COLLIDING_SHARE}-{HULL_ARTEFACT_SHARE}".encode())
    arrays = [model.lowerPositionLimit, model.upperPositionLimit, np.asarray(q0, dtype=float),
              np.asarray(model.parents, dtype=float)]
    arrays += [m.homogeneous for m in model.jointPlacements]
    for joint in model.joints:
        digest.update(joint.shortname().encode())
        axis = getattr(joint.extract(), "axis", None)
        if axis is not None:
            arrays.append(np.asarray(axis, dtype=float))
    for g, shape in zip(col.geometryObjects, convex, strict=True):
        arrays += [np.array([g.parentJoint], dtype=float), g.placement.homogeneous,
                   _shape_signature(shape)]
        if os.path.isfile(str(g.meshPath)):
            digest.update(hullcache.hull_key(g.meshPath, np.asarray(g.meshScale)).encode())
    for a in arrays:
        digest.update(np.ascontiguousarray(a, dtype="<f8").tobytes())
    return digest.hexdigest()


def _shape_signature(shape: coal.CollisionGeometry) -> np.ndarray:
    if isinstance(shape, coal.ConvexBase):
        return np.asarray(shape.points(), dtype=float).ravel()
    shape.computeLocalAABB()
    return np.array([float(shape.aabb_radius), *np.asarray(shape.aabb_center, dtype=float),
                     float(shape.getNodeType())])


def _colliding(model: pin.Model, col: pin.GeometryModel,
               convex: Sequence[coal.CollisionGeometry], pairs: np.ndarray, q: np.ndarray,
               geometry: Sequence[coal.CollisionGeometry]) -> tuple[np.ndarray, np.ndarray]:
    """Which ``pairs`` collide at ``q``: ``(convex shapes, geometry)``; the ``geometry`` (inside
    its convex shape) is only checked where the convex shapes collide, these where their
    bounding spheres meet."""
    data, gdata = model.createData(), col.createData()
    pin.updateGeometryPlacements(model, data, col, gdata, np.asarray(q, dtype=float))
    poses = [coal.Transform3s(m.rotation, m.translation) for m in gdata.oMg]
    for shape in convex:
        shape.computeLocalAABB()
    centres = np.array([p.transform(np.asarray(s.aabb_center))
                        for p, s in zip(poses, convex, strict=True)])
    radii = np.array([float(s.aabb_radius) for s in convex])
    near = (np.linalg.norm(centres[pairs[:, 0]] - centres[pairs[:, 1]], axis=1)
            <= radii[pairs[:, 0]] + radii[pairs[:, 1]])
    hull, mesh = np.zeros(len(pairs), dtype=bool), np.zeros(len(pairs), dtype=bool)
    request = coal.CollisionRequest()
    for k in np.flatnonzero(near):
        a, b = pairs[k]
        hull[k] = mesh[k] = coal.collide(convex[a], poses[a], convex[b], poses[b], request,
                                         coal.CollisionResult()) > 0
        if hull[k] and (geometry[a] is not convex[a] or geometry[b] is not convex[b]):
            mesh[k] = coal.collide(geometry[a], poses[a], geometry[b], poses[b], request,
                                   coal.CollisionResult()) > 0
    return hull, mesh


def _paper_control_points(model: pin.Model, ee: str) -> tuple[ControlPoint, ...]:
    """The paper's control points: every joint origin, every link midpoint, the end effector."""
    points = []
    fid = frame_id(model, ee)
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
