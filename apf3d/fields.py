"""Potential fields of the paper (eq. 1-10) and the joint-limit field, with their gradients.

Every function is pure numpy and vectorised over control points or pairs.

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

#: Distances (m) below this are treated as this in the 1/D barrier.
MIN_DISTANCE = 1e-3

_LEVI_CIVITA = np.zeros((3, 3, 3))
_LEVI_CIVITA[0, 1, 2] = _LEVI_CIVITA[1, 2, 0] = _LEVI_CIVITA[2, 0, 1] = 1.0
_LEVI_CIVITA[0, 2, 1] = _LEVI_CIVITA[2, 1, 0] = _LEVI_CIVITA[1, 0, 2] = -1.0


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
    sq = np.einsum("ij,ij->i", error, error)
    if sq.max(initial=0.0) <= conic_distance**2:  # all quadratic: the common case near the goal
        return -gain * error, float(0.5 * gain * sq.sum())
    dist = np.sqrt(sq)
    far = dist > conic_distance
    scale = np.where(far, conic_distance / np.maximum(dist, 1e-12), 1.0)
    potential = np.where(far, conic_distance * dist - 0.5 * conic_distance**2, 0.5 * dist**2)
    return -gain * scale[:, None] * error, float(gain * potential.sum())


def repulsive(
    distance: np.ndarray, gain: float, influence: float | np.ndarray
) -> tuple[np.ndarray, float]:
    """Magnitudes ``-dU/dD`` (>= 0) and total potential of pairs at ``distance`` (m).

    Args:
        distance: (P,) signed distances (m).
        gain: K_rep, scalar or per pair.
        influence: Q* (m), scalar or per pair.
    """
    d = np.maximum(distance, MIN_DISTANCE)
    inv = np.maximum(1.0 / d - 1.0 / influence, 0.0)  # 0 outside Q*
    return gain * inv / d**2, float(0.5 * np.sum(gain * inv * inv))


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
    if margin <= 0 or gain <= 0 or ((q - lower).min() >= margin and (upper - q).min() >= margin):
        return np.zeros(q.shape), 0.0
    d_lo = np.maximum(q - lower, MIN_DISTANCE)
    d_hi = np.maximum(upper - q, MIN_DISTANCE)
    inv_lo = np.where(d_lo < margin, 1.0 / d_lo - 1.0 / margin, 0.0)
    inv_hi = np.where(d_hi < margin, 1.0 / d_hi - 1.0 / margin, 0.0)
    force = gain * (inv_lo / d_lo**2 - inv_hi / d_hi**2)
    return force, float(0.5 * gain * (np.dot(inv_lo, inv_lo) + np.dot(inv_hi, inv_hi)))


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross products of (P, 3) arrays (one einsum: cheaper than np.cross here)."""
    return np.einsum("ijk,nj,nk->ni", _LEVI_CIVITA, a, b)


def joint_moment(
    jacobian: np.ndarray, support: np.ndarray, points: np.ndarray, forces: np.ndarray,
    joints: np.ndarray,
) -> np.ndarray:
    """``M = sum_i J_i^T F_i`` (eq. 15) for forces ``F_i`` at world points ``p_i``.

    Args:
        jacobian: pinocchio's world-frame joint Jacobians ``data.J``, shape (6, nv).
        support: (njoints, nv) mask of the joints that move each joint.
        points: (P, 3) application points (m).
        forces: (P, 3) forces.
        joints: (P,) parent joint of each point.

    Returns:
        (nv,) joint moments. The force at ``p`` is the wrench ``(F, p x F)`` at the world
        origin, and column ``k`` of ``J_p`` is ``v_k + w_k x p``, so ``J_p^T F = J^T (F, p x F)``
        restricted to the joints that support the point.
    """
    wrench = np.concatenate([forces, cross(points, forces)], axis=1)
    # einsum, not matmul: tiny BLAS calls are slow, and erratic when threads contend.
    return np.einsum("pi,ik,pk->k", wrench, jacobian, support[joints], optimize=False)
