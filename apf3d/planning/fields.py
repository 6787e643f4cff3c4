"""Potential fields of the paper (eq. 1-10) and the joint-limit field, with their gradients.

The per-step functions are compiled with numba (no fastmath: IEEE arithmetic in a fixed order,
so results are reproducible bit for bit); on this planner's small arrays one compiled call costs
about as much as one numpy operation, and a step needs dozens of those.

* Attraction (eq. 1-4, with the conic switch the paper mentions): with ``e = p - p_goal`` and
  ``d = |e|``, ``U = 1/2 K_att d^2`` for ``d <= d*`` and ``U = K_att d* d - 1/2 K_att d*^2``
  beyond, so the force ``F = -dU/dp`` is ``-K_att e`` near the goal and has the constant magnitude
  ``K_att d*`` far away. ``U`` and ``F`` are continuous at ``d = d*``.
* Repulsion (eq. 5-7): ``U = 1/2 K_rep (1/D - 1/Q*)^2`` for ``D <= Q*``, else 0, with ``D`` the
  distance to the obstacle. Penetrating pairs (``D <= 0``) use ``D = min_distance`` (m) so the
  push stays finite and points out of the obstacle.
* Joint limits: the same barrier in joint space, ``U = 1/2 K_lim (1/d - 1/rho)^2`` for a joint at
  distance ``d < rho`` (rad) from a limit.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: Distances (m) below this are treated as this in the 1/D barrier.
MIN_DISTANCE = 1e-3

def attractive(
    error: np.ndarray, gain: float, conic_distance: float
) -> tuple[np.ndarray, float]:
    """Attractive forces and total potential of points at ``error = p - p_goal`` (m).

    Args:
        error: (P, 3) offsets of the points from their goals (m).
        gain: K_att.
        conic_distance: d* (m): quadratic inside, conic outside.

    Returns:
        (forces (P, 3), potential).
    """
    return _attractive(np.ascontiguousarray(error, dtype=float), float(gain),
                       float(conic_distance))


@njit(cache=True)
def _attractive(error, gain, conic_distance):  # pragma: no cover - compiled
    force = np.empty_like(error)
    potential = 0.0
    for i in range(error.shape[0]):
        x, y, z = error[i, 0], error[i, 1], error[i, 2]
        sq = x * x + y * y + z * z
        if sq <= conic_distance * conic_distance:
            scale = gain
            potential += 0.5 * sq
        else:
            dist = np.sqrt(sq)
            scale = gain * conic_distance / max(dist, 1e-12)
            potential += conic_distance * dist - 0.5 * conic_distance * conic_distance
        force[i, 0], force[i, 1], force[i, 2] = -scale * x, -scale * y, -scale * z
    return force, gain * potential


def repulsive(
    distance: np.ndarray, gain: float | np.ndarray, influence: float | np.ndarray
) -> tuple[np.ndarray, float]:
    """Magnitudes ``-dU/dD`` (>= 0) and total potential of pairs at ``distance`` (m).

    Args:
        distance: (P,) signed distances (m).
        gain: K_rep, scalar or per pair.
        influence: Q* (m), scalar or per pair.
    """
    d = np.ascontiguousarray(distance, dtype=float)
    gains = np.ascontiguousarray(np.broadcast_to(np.asarray(gain, dtype=float), d.shape))
    infl = np.ascontiguousarray(np.broadcast_to(np.asarray(influence, dtype=float), d.shape))
    return _repulsive(d.ravel(), gains.ravel(), infl.ravel())


@njit(cache=True)
def _repulsive(distance, gains, influences):  # pragma: no cover - compiled
    mag = np.empty_like(distance)
    potential = 0.0
    for i in range(distance.shape[0]):
        mag[i], u = _barrier(distance[i], gains[i], influences[i])
        potential += u
    return mag, potential


@njit(cache=True)
def _barrier(distance, gain, influence):  # pragma: no cover - compiled
    """(-dU/dD, U) of eq. 5-7 at one distance."""
    d = max(distance, MIN_DISTANCE)
    inv = max(1.0 / d - 1.0 / influence, 0.0)  # 0 outside Q*
    return gain * inv / (d * d), 0.5 * gain * inv * inv


def joint_limit(
    q: np.ndarray, lower: np.ndarray, upper: np.ndarray, margin: float, gain: float
) -> tuple[np.ndarray, float]:
    """Generalised force (-dU/dq) and potential of the joint-limit barrier.

    Args:
        q: configuration (rad).
        lower: lower limits (rad).
        upper: upper limits (rad).
        margin: rho (rad), the barrier acts within this distance of a limit.
        gain: K_lim.
    """
    return _joint_limit(np.ascontiguousarray(q, dtype=float), lower, upper, float(margin),
                        float(gain))


@njit(cache=True)
def _joint_limit(q, lower, upper, margin, gain):  # pragma: no cover - compiled
    force = np.zeros(q.shape[0])
    potential = 0.0
    if margin <= 0.0 or gain <= 0.0:
        return force, potential
    for i in range(q.shape[0]):
        d = max(q[i] - lower[i], MIN_DISTANCE)
        if d < margin:
            inv = 1.0 / d - 1.0 / margin
            force[i] += gain * inv / (d * d)
            potential += 0.5 * gain * inv * inv
        d = max(upper[i] - q[i], MIN_DISTANCE)
        if d < margin:
            inv = 1.0 / d - 1.0 / margin
            force[i] -= gain * inv / (d * d)
            potential += 0.5 * gain * inv * inv
    return force, potential


def joint_moment(
    jacobian: np.ndarray, support: np.ndarray, points: np.ndarray, forces: np.ndarray,
    joints: np.ndarray,
) -> np.ndarray:
    """``M = sum_i J_i^T F_i`` (eq. 15) for forces ``F_i`` at world points ``p_i``.

    Args:
        jacobian: world-frame joint Jacobians (pinocchio's ``data.J``), shape (6, nv).
        support: (njoints, nv) mask of the joints that move each joint.
        points: (P, 3) application points (m).
        forces: (P, 3) forces.
        joints: (P,) parent joint of each point.

    Returns:
        (nv,) joint moments. The force at ``p`` is the wrench ``(F, p x F)`` at the world
        origin, and column ``k`` of ``J_p`` is ``v_k + w_k x p``, so ``J_p^T F = J^T (F, p x F)``
        restricted to the joints that support the point.
    """
    out = np.zeros(jacobian.shape[1])
    _add_moment(jacobian, support, np.ascontiguousarray(points, dtype=float),
                np.ascontiguousarray(forces, dtype=float),
                np.ascontiguousarray(joints, dtype=np.int64), 1.0, out)
    return out


@njit(cache=True)
def _add_moment(jacobian, support, points, forces, joints, sign, out):  # pragma: no cover
    """``out += sign * sum_i J_i^T F_i`` (compiled; see :func:`joint_moment`)."""
    for i in range(points.shape[0]):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        fx, fy, fz = sign * forces[i, 0], sign * forces[i, 1], sign * forces[i, 2]
        tx, ty, tz = py * fz - pz * fy, pz * fx - px * fz, px * fy - py * fx
        mask = support[joints[i]]
        for k in range(jacobian.shape[1]):
            if mask[k] != 0.0:
                out[k] += (jacobian[0, k] * fx + jacobian[1, k] * fy + jacobian[2, k] * fz
                           + jacobian[3, k] * tx + jacobian[4, k] * ty + jacobian[5, k] * tz)


def repulsion_moment(
    jacobian: np.ndarray, support: np.ndarray, distance: np.ndarray, normal: np.ndarray,
    point: np.ndarray, joint: np.ndarray, other: np.ndarray, other_joint: np.ndarray,
    is_self: np.ndarray, gains: tuple[float, float], influences: tuple[float, float],
    out: np.ndarray, scale: float = 1.0,
) -> tuple[float, float]:
    """Add the repulsion's ``sum_i J_i^T F_i`` to ``out``; return its potential, and the
    potential it would have with ``scale = 1``.

    Pair ``i`` pushes its robot point along ``normal[i]`` with magnitude ``-dU/dD``
    (:func:`repulsive`); a robot-robot pair also pushes its other point the opposite way.
    ``gains`` and ``influences`` are (robot-obstacle, robot-robot) K_rep and Q* (m); every
    gain is multiplied by ``scale``.
    """
    return _repulsion_moment(jacobian, support, distance, normal, point, joint, other,
                             other_joint, is_self, gains[0], gains[1], influences[0],
                             influences[1], scale, out)


@njit(cache=True)
def _repulsion_moment(jacobian, support, distance, normal, point, joint, other, other_joint,
                      is_self, env_gain, self_gain, env_influence, self_influence, scale,
                      out):  # pragma: no cover - compiled
    n = distance.shape[0]
    force = np.empty((n, 3))
    potential = unscaled = 0.0
    for i in range(n):
        gain, influence = (self_gain, self_influence) if is_self[i] else \
            (env_gain, env_influence)
        mag, u = _barrier(distance[i], gain * scale, influence)
        potential += u
        unscaled += _barrier(distance[i], gain, influence)[1]
        for r in range(3):
            force[i, r] = mag * normal[i, r]
    _add_moment(jacobian, support, point, force, joint, 1.0, out)
    selfs = np.flatnonzero(is_self)
    if selfs.size:
        _add_moment(jacobian, support, other[selfs], force[selfs], other_joint[selfs], -1.0,
                    out)
    return potential, unscaled


@njit(cache=True)
def field(jacobian, support, points, goals, att_joint, att_gain, conic_distance,
          distance, normal, point, joint, other, other_joint, is_self, lower_bound,
          env_gain, self_gain, env_influence, self_influence,
          q, lower, upper, limit_margin, limit_gain, q_goal, joint_gain, repulsion_scaling
          ):  # pragma: no cover - compiled
    """The whole field of one configuration in one call: attraction of the points to their
    goals, repulsion of the contacts, the joint-limit barrier and the joint-space attraction.

    ``q_goal`` is the joint goal (empty for a position goal); the repulsion is scaled by
    ``min(1, |q - q_goal|_2 / repulsion_scaling)`` for a joint goal, by ``min(1, |p_0 - goal_0|
    / repulsion_scaling)`` for a position goal (1 when ``repulsion_scaling <= 0``).

    Returns (moment (nv,), potential, the repulsion's potential at scale 1, goal distance
    (``|q - q_goal|_inf`` rad or ``|p_0 - goal_0|`` m), robot-obstacle clearance (m, the
    smallest robot-obstacle distance and ``lower_bound``)). The same numbers as
    :func:`attractive`, :func:`joint_moment`, :func:`repulsion_moment` and
    :func:`joint_limit` called one by one, up to the order of the sums.
    """
    nv = q.shape[0]
    force, u_att = _attractive(points - goals, att_gain, conic_distance)
    moment = np.zeros(nv)
    _add_moment(jacobian, support, points, force, att_joint, 1.0, moment)
    if q_goal.shape[0]:
        goal_distance = 0.0
        sq = 0.0
        for k in range(nv):
            e = q[k] - q_goal[k]
            goal_distance = max(goal_distance, abs(e))
            sq += e * e
        scale_distance = np.sqrt(sq)
    else:
        x, y, z = points[0, 0] - goals[0, 0], points[0, 1] - goals[0, 1], points[0, 2] - goals[0, 2]
        goal_distance = np.sqrt(x * x + y * y + z * z)
        scale_distance = goal_distance
    scale = 1.0 if repulsion_scaling <= 0.0 else min(1.0, scale_distance / repulsion_scaling)
    u_rep = u_rep1 = 0.0
    if distance.shape[0]:
        u_rep, u_rep1 = _repulsion_moment(jacobian, support, distance, normal, point, joint,
                                          other, other_joint, is_self, env_gain, self_gain,
                                          env_influence, self_influence, scale, moment)
    f_lim, u_lim = _joint_limit(q, lower, upper, limit_margin, limit_gain)
    if q_goal.shape[0] and joint_gain != 0.0:
        sq = 0.0
        for k in range(nv):
            e = q[k] - q_goal[k]
            f_lim[k] -= joint_gain * e
            sq += e * e
        u_lim += 0.5 * joint_gain * sq
    for k in range(nv):
        moment[k] += f_lim[k]
    clearance = lower_bound
    for i in range(distance.shape[0]):
        if not is_self[i]:
            clearance = min(clearance, distance[i])
    return moment, u_att + u_rep + u_lim, u_rep1, goal_distance, clearance
