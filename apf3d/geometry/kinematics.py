"""Joint poses and world-frame joint Jacobians of a pinocchio model, in one compiled call.

The planner needs, at every evaluated configuration, the world pose of every joint (to place the
robot's shapes and control points) and pinocchio's world-frame joint Jacobian ``data.J`` (to map
forces to joint moments). ``pin.computeJointJacobians`` does the C++ work in about 1.5 us, but
reading the joint poses back through the Python bindings costs about 12 us for the Panda (one
small array per joint): more than the rest of a step's kinematics. :class:`Kinematics` computes
both in one numba kernel for models whose joints are all one-degree-of-freedom revolute or
prismatic joints (``JointModelR{X,Y,Z}``, ``JointModelRevoluteUnaligned``,
``JointModelP{X,Y,Z}``, ``JointModelPrismaticUnaligned``: every arm of example-robot-data); any
other model (a free flyer, a spherical joint, a continuous joint stored as cos/sin, mimic joints)
goes through pinocchio and gives the same numbers. The model itself always comes from
pinocchio: joint placements, axes, parents and the tree order are read from ``pin.Model``, and
the tests compare both paths with ``computeJointJacobians`` to rounding.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numba import njit

_REVOLUTE = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0),
             "JointModelRZ": (0.0, 0.0, 1.0)}
_PRISMATIC = {"JointModelPX": (1.0, 0.0, 0.0), "JointModelPY": (0.0, 1.0, 0.0),
              "JointModelPZ": (0.0, 0.0, 1.0)}

#: joint kinds of the compiled kernel
_UNIVERSE, _REV, _PRI = 0, 1, 2


def _joint_axis(joint: pin.JointModel) -> tuple[int, np.ndarray] | None:
    """(kind, unit axis in the joint frame) of a supported joint, else None."""
    name = joint.shortname()
    if joint.nq != 1 or joint.nv != 1:
        return None
    if name in _REVOLUTE:
        return _REV, np.array(_REVOLUTE[name])
    if name in _PRISMATIC:
        return _PRI, np.array(_PRISMATIC[name])
    if name in ("JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned"):
        axis = np.array(joint.extract().axis, dtype=float)
        if not abs(float(np.linalg.norm(axis)) - 1.0) <= 1e-12:
            return None  # pinocchio takes the axis as given: leave such a model to it
        return (_REV if name == "JointModelRevoluteUnaligned" else _PRI), axis
    return None


@dataclass(frozen=True)
class ChainArrays:
    """A joint tree of 1-DoF joints as the arrays of :func:`forward_chain` (nj = njoints).

    Attributes:
        parent: (nj,) parent joint of each joint (the universe is its own parent, 0).
        kind: (nj,) 0 for the universe, 1 revolute, 2 prismatic.
        axis: (nj, 3) unit axis of each joint in its own frame.
        index: (nj, 2) ``idx_q``, ``idx_v`` of each joint.
        placement: (nj, 4, 4) joint placements in the parent frames.
    """

    parent: np.ndarray
    kind: np.ndarray
    axis: np.ndarray
    index: np.ndarray
    placement: np.ndarray

    @classmethod
    def of(cls, model: pin.Model, axes: list[tuple[int, np.ndarray]] | None) -> ChainArrays:
        """The arrays of ``model`` with the (kind, axis) ``axes`` of its joints 1..nj-1
        (:func:`_joint_axis`); None leaves kinds, axes, indices and placements at their
        defaults."""
        nj = model.njoints
        kind = np.zeros(nj, dtype=np.int64)
        axis = np.zeros((nj, 3))
        index = np.zeros((nj, 2), dtype=np.int64)  # idx_q, idx_v
        placement = np.tile(np.eye(4), (nj, 1, 1))
        for j, item in enumerate(axes or (), start=1):
            kind[j], axis[j] = item
            index[j] = model.joints[j].idx_q, model.joints[j].idx_v
            placement[j] = model.jointPlacements[j].homogeneous
        return cls(np.array(list(model.parents), dtype=np.int64), kind, axis, index, placement)


class Kinematics:
    """World joint poses ``(njoints, 4, 4)`` and Jacobian ``(6, nv)`` of ``model`` at ``q``.

    Args:
        model: any pinocchio model.

    Attributes:
        compiled: True when the compiled kernel is used (every joint a supported 1-DoF joint).
        data: the pinocchio data of the fallback (the compiled path leaves it untouched).
        chain: the :class:`ChainArrays` of the compiled kernel (meaningful when ``compiled``;
            e.g. for a caller's own compiled loop over :func:`forward_chain`).
        poses: (njoints, 4, 4) world poses of the joints at the last :meth:`update` (the
            universe first); updated in place.
        jacobian: (6, nv) pinocchio's world-frame joint Jacobian ``data.J`` at the last
            :meth:`update`; updated in place.
    """

    def __init__(self, model: pin.Model) -> None:
        self.model = model
        self.data = model.createData()
        axes = [_joint_axis(model.joints[j]) for j in range(1, model.njoints)]
        supported = [a for a in axes if a is not None]
        self.compiled = len(supported) == len(axes) and model.nq == model.nv
        self.chain = ChainArrays.of(model, supported if self.compiled else None)
        self.poses = np.tile(np.eye(4), (model.njoints, 1, 1))
        self.jacobian = np.zeros((6, model.nv))

    def update(self, q: np.ndarray) -> None:
        """Joint poses and Jacobian at ``q`` (a configuration vector of the model)."""
        if self.compiled:
            chain = self.chain
            forward_chain(q, chain.parent, chain.kind, chain.axis, chain.index, chain.placement,
                          self.poses, self.jacobian)
            return
        pin.computeJointJacobians(self.model, self.data, q)
        self.poses[:] = [pose.homogeneous for pose in self.data.oMi.tolist()]
        self.jacobian[:] = np.asarray(self.data.J).reshape(6, -1)


@njit(cache=True)
def forward_chain(q, parent, kind, axis, index, placement, poses,
                  jac):  # pragma: no cover - compiled
    """Joint poses ``poses`` (nj, 4, 4) and pinocchio's ``data.J`` ``jac`` (6, nv), written in
    place, for 1-DoF joints.

    Column ``k`` of ``data.J`` is the spatial velocity, in the world frame and at the world
    origin, of joint ``k``'s unit motion: ``(o x a, a)`` for a revolute joint with world axis
    ``a`` through ``o``; ``(a, 0)`` for a prismatic joint.
    """
    nj = parent.shape[0]
    jac[:] = 0.0
    local = np.empty((4, 4))
    for r in range(4):
        for c in range(4):
            poses[0, r, c] = 1.0 if r == c else 0.0
    for j in range(1, nj):
        # local = jointPlacement * motion(q)
        x, y, z = axis[j, 0], axis[j, 1], axis[j, 2]
        v = q[index[j, 0]]
        m = np.empty((3, 3))
        t = np.zeros(3)
        if kind[j] == 1:
            s, co = np.sin(v), np.cos(v)
            ic = 1.0 - co
            m[0, 0] = co + x * x * ic
            m[0, 1] = x * y * ic - z * s
            m[0, 2] = x * z * ic + y * s
            m[1, 0] = y * x * ic + z * s
            m[1, 1] = co + y * y * ic
            m[1, 2] = y * z * ic - x * s
            m[2, 0] = z * x * ic - y * s
            m[2, 1] = z * y * ic + x * s
            m[2, 2] = co + z * z * ic
        else:
            for r in range(3):
                for c in range(3):
                    m[r, c] = 1.0 if r == c else 0.0
            t[0], t[1], t[2] = x * v, y * v, z * v
        pl = placement[j]
        for r in range(3):
            for c in range(3):
                local[r, c] = pl[r, 0] * m[0, c] + pl[r, 1] * m[1, c] + pl[r, 2] * m[2, c]
            local[r, 3] = pl[r, 0] * t[0] + pl[r, 1] * t[1] + pl[r, 2] * t[2] + pl[r, 3]
        par = poses[parent[j]]
        for r in range(3):
            for c in range(4):
                acc = par[r, 0] * local[0, c] + par[r, 1] * local[1, c] + par[r, 2] * local[2, c]
                poses[j, r, c] = acc + (par[r, 3] if c == 3 else 0.0)
        poses[j, 3, 0] = poses[j, 3, 1] = poses[j, 3, 2] = 0.0
        poses[j, 3, 3] = 1.0
        # world axis and origin of the joint
        wa = np.empty(3)
        for r in range(3):
            wa[r] = poses[j, r, 0] * x + poses[j, r, 1] * y + poses[j, r, 2] * z
        k = index[j, 1]
        if kind[j] == 1:
            o0, o1, o2 = poses[j, 0, 3], poses[j, 1, 3], poses[j, 2, 3]
            jac[0, k] = o1 * wa[2] - o2 * wa[1]
            jac[1, k] = o2 * wa[0] - o0 * wa[2]
            jac[2, k] = o0 * wa[1] - o1 * wa[0]
            jac[3, k], jac[4, k], jac[5, k] = wa[0], wa[1], wa[2]
        else:
            jac[0, k], jac[1, k], jac[2, k] = wa[0], wa[1], wa[2]


def displacement_bounds(model: pin.Model, parents: np.ndarray, centers: np.ndarray,
                        radii: np.ndarray) -> np.ndarray | None:
    """How far (m) any point of a body can move per unit motion of each joint, whatever the
    configuration: ``B[i, g]`` bounds the displacement of body ``g`` per radian (or metre) of
    configuration coordinate ``i``, so a straight joint-space motion ``dq`` moves no point of
    body ``g`` by more than ``B[:, g] @ |dq|`` (the speed of a point is a sum of
    ``|w_j x (x - o_j)| <= |dq_j| |x - o_j|`` over revolute joints and ``|dq_j|`` over prismatic
    ones, and ``|x - o_j|`` is at most the joint translations from joint ``j`` down to the
    body's joint, plus the prismatic travel on the way, plus the body's bounding sphere).

    Args:
        model: a pinocchio model.
        parents: (n,) joint of each body.
        centers: (n, 3) centre of each body's bounding sphere in its joint's frame.
        radii: (n,) radius of each body's bounding sphere.

    Returns:
        (nq, n) bounds, or None when a joint is not a 1-DoF revolute or prismatic joint (the
        bound would not hold for its coordinates).
    """
    found = [_joint_axis(model.joints[k]) for k in range(1, model.njoints)]
    kinds = [_UNIVERSE] + [a[0] for a in found if a is not None]
    if len(kinds) != model.njoints:
        return None
    travel = np.zeros(model.njoints)  # the largest |q| of each prismatic joint
    for k in range(1, model.njoints):
        if kinds[k] == _PRI:
            i = model.joints[k].idx_q
            travel[k] = max(abs(float(model.lowerPositionLimit[i])),
                            abs(float(model.upperPositionLimit[i])))
    out = np.zeros((model.nq, len(parents)))
    for g, (joint, centre, radius) in enumerate(zip(parents, centers, radii, strict=True)):
        reach = float(np.linalg.norm(centre)) + float(radius)  # from joint ``joint``'s origin
        k = int(joint)
        while k > 0:
            out[model.joints[k].idx_q, g] = reach if kinds[k] == _REV else 1.0
            # joint k's origin is placed in its parent's frame, then moved by its own travel
            reach += float(np.linalg.norm(model.jointPlacements[k].translation)) + travel[k]
            k = model.parents[k]
    return out
