"""SE3 in numpy: exp/log with twists ordered [tau, phi], compose, invert, act, trajectories.

Transforms are (*, 4, 4) homogeneous matrices. A transform ``T_1to2`` maps camera-1 coordinates
to camera-2 coordinates (see :mod:`emr_infer.conventions`). Twists are (*, 6) with the
translation part first; the translation part of ``se3_log(T)`` is ``V(phi)^-1 t``, not ``t``.

This module is the reference implementation that the torch SE3 of ``models_src`` is tested
against.
"""

from __future__ import annotations

import numpy as np

# Below this rotation angle (radians) the closed forms switch to their Taylor expansions.
SMALL_ANGLE = 1e-3


def _check_last(x: np.ndarray, shape: tuple[int, ...], name: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.shape[x.ndim - len(shape):] != shape or x.ndim < len(shape):
        raise ValueError(f"{name} must have shape (*, {', '.join(map(str, shape))}), got {x.shape}")
    return x


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix: ``skew(v) @ w == cross(v, w)``. v (*, 3) -> (*, 3, 3)."""
    v = _check_last(v, (3,), "v")
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = np.zeros_like(x)
    return np.stack([o, -z, y, z, o, -x, -y, x, o], axis=-1).reshape(v.shape[:-1] + (3, 3))


def _exp_coefficients(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """a = sin(t)/t, b = (1 - cos t)/t^2, c = (t - sin t)/t^3, with Taylor forms near 0."""
    small = theta < SMALL_ANGLE
    t = np.where(small, 1.0, theta)
    t2 = theta * theta
    a = np.where(small, 1.0 - t2 / 6.0, np.sin(t) / t)
    b = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(t)) / (t * t))
    c = np.where(small, 1.0 / 6.0 - t2 / 120.0, (t - np.sin(t)) / (t * t * t))
    return a, b, c


def _skew_squared(phi: np.ndarray, theta2: np.ndarray) -> np.ndarray:
    """[phi]x^2 = phi phi^T - |phi|^2 I, without a matrix product. (*, 3) -> (*, 3, 3)."""
    return phi[..., :, None] * phi[..., None, :] - theta2[..., None, None] * np.eye(3)


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rodrigues' formula. phi (*, 3) axis-angle radians -> R (*, 3, 3)."""
    phi = _check_last(phi, (3,), "phi")
    theta2 = np.einsum("...i,...i->...", phi, phi)
    a, b, _ = _exp_coefficients(np.sqrt(theta2))
    return (np.eye(3) + a[..., None, None] * skew(phi)
            + b[..., None, None] * _skew_squared(phi, theta2))


def so3_log(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`so3_exp` for angles in [0, pi]. R (*, 3, 3) -> phi (*, 3).

    Goes through the unit quaternion (w, v) of R and uses phi = 2 atan(|v| / w) v / |v|, which
    is stable at 0 and at pi and invariant to the quaternion's sign.
    """
    R = _check_last(R, (3, 3), "R")
    q = _rotation_to_quaternion(R)
    w, v = q[..., 3], q[..., :3]
    sign = np.where(w < 0, -1.0, 1.0)
    w, v = w * sign, v * sign[..., None]
    n = np.linalg.norm(v, axis=-1)
    small = n < 1e-8
    n_safe = np.where(small, 1.0, n)
    # 2 atan(n / w) / n, with its Taylor form 2/w - 2/3 n^2 / w^3 near n = 0 (w ~ 1 there).
    scale = np.where(small, 2.0 / np.maximum(w, 1e-12) - (2.0 / 3.0) * n * n / np.maximum(w, 1e-12) ** 3,
                     2.0 * np.arctan2(n_safe, w) / n_safe)
    return scale[..., None] * v


def _rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """R (*, 3, 3) -> unit quaternion (*, 4) as (x, y, z, w), by Shepperd's method.

    Computed on a component-major copy (3, 3, *), so that each entry's arithmetic runs over
    contiguous memory (a field of 48,000 rotations: about 3x faster than on the strided view).
    """
    m = np.ascontiguousarray(np.moveaxis(R, (-2, -1), (0, 1)))
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    # Four candidate solutions (4 candidates, 4 components, *), pick the best-conditioned per element.
    cand = np.stack([
        np.stack([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1], 1 + tr]),
        np.stack([1 + m[0, 0] - m[1, 1] - m[2, 2], m[0, 1] + m[1, 0], m[0, 2] + m[2, 0], m[2, 1] - m[1, 2]]),
        np.stack([m[0, 1] + m[1, 0], 1 - m[0, 0] + m[1, 1] - m[2, 2], m[1, 2] + m[2, 1], m[0, 2] - m[2, 0]]),
        np.stack([m[0, 2] + m[2, 0], m[1, 2] + m[2, 1], 1 - m[0, 0] - m[1, 1] + m[2, 2], m[1, 0] - m[0, 1]]),
    ])
    best = np.argmax(np.stack([tr, m[0, 0], m[1, 1], m[2, 2]]), axis=0)
    q = np.take_along_axis(cand, best[None, None], axis=0)[0]
    q = q / np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return np.moveaxis(q, 0, -1)


def _v_apply(phi: np.ndarray, x: np.ndarray, inverse: bool = False) -> np.ndarray:
    """V(phi) x or V(phi)^-1 x, by cross products. phi, x (*, 3) -> (*, 3).

    V = I + b [phi]x + c [phi]x^2 is the left Jacobian of SO3;
    V^-1 = I - 1/2 [phi]x + e [phi]x^2 with e = (1 - t cos(t/2) / (2 sin(t/2))) / t^2.
    """
    theta = np.linalg.norm(phi, axis=-1)
    if inverse:
        small = theta < SMALL_ANGLE
        t = np.where(small, 1.0, theta)
        first = np.full_like(theta, -0.5)
        second = np.where(small, 1.0 / 12.0 + theta * theta / 720.0,
                          (1.0 - t * np.cos(t / 2) / (2 * np.sin(t / 2))) / (t * t))
    else:
        _, first, second = _exp_coefficients(theta)
    cross = np.cross(phi, x)
    return x + first[..., None] * cross + second[..., None] * np.cross(phi, cross)


def from_rt(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Assemble (*, 4, 4) transforms from rotations (*, 3, 3) and translations (*, 3)."""
    R = _check_last(R, (3, 3), "R")
    t = _check_last(t, (3,), "t")
    shape = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros(shape + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """Exponential map. xi (*, 6) twist [tau, phi] -> T (*, 4, 4) with t = V(phi) tau."""
    xi = _check_last(xi, (6,), "xi")
    tau, phi = xi[..., :3], xi[..., 3:]
    return from_rt(so3_exp(phi), _v_apply(phi, tau))


def se3_log(T: np.ndarray) -> np.ndarray:
    """Logarithm map. T (*, 4, 4) -> xi (*, 6) = [V(phi)^-1 t, phi]."""
    T = _check_last(T, (4, 4), "T")
    phi = so3_log(T[..., :3, :3])
    tau = _v_apply(phi, T[..., :3, 3], inverse=True)
    return np.concatenate([tau, phi], axis=-1)


def se3_inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms (*, 4, 4): [R^T, -R^T t]."""
    T = _check_last(T, (4, 4), "T")
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return from_rt(Rt, -(Rt @ T[..., :3, 3:4])[..., 0])


def se3_compose(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A @ B: apply B first, then A. Both (*, 4, 4), broadcast."""
    return _check_last(A, (4, 4), "A") @ _check_last(B, (4, 4), "B")


def se3_act(T: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Apply transforms to points: R X + t. T (*, 4, 4), X (*, 3) broadcast -> (*, 3)."""
    T = _check_last(T, (4, 4), "T")
    X = _check_last(X, (3,), "X")
    return (T[..., :3, :3] @ X[..., None])[..., 0] + T[..., :3, 3]


def to_3x4(T: np.ndarray) -> np.ndarray:
    """(*, 4, 4) -> (*, 3, 4), the top three rows (KITTI pose/calib layout)."""
    return _check_last(T, (4, 4), "T")[..., :3, :].copy()


def from_3x4(P: np.ndarray) -> np.ndarray:
    """(*, 3, 4) -> (*, 4, 4) with the implied bottom row [0, 0, 0, 1]."""
    P = _check_last(P, (3, 4), "P")
    return from_rt(P[..., :3, :3], P[..., :3, 3])


def se3_weighted_mean(T: np.ndarray, weights: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """Weighted mean in the Lie algebra: Exp(sum w Log T / (sum w + eps)).

    This is EMR-MSF's ego-motion aggregation. Args: T (*, 4, 4) transforms (any leading shape,
    e.g. a (H, W) field), weights (*) non-negative, same leading shape. Returns (4, 4).
    """
    T = _check_last(T, (4, 4), "T")
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != T.shape[:-2]:
        raise ValueError(f"weights shape {w.shape} must match the transforms' {T.shape[:-2]}")
    xi = se3_log(T).reshape(-1, 6)
    w = w.reshape(-1)
    return se3_exp((w[:, None] * xi).sum(0) / (w.sum() + eps))


def chain_trajectory(T_ego: np.ndarray, start: np.ndarray | None = None) -> np.ndarray:
    """Chain relative motions into camera-to-world poses.

    Args:
        T_ego: (N, 4, 4) ego-motions, T_ego[k] maps camera-k coordinates to camera-(k+1).
        start: (4, 4) pose of camera 0 (default identity).
    Returns:
        (N+1, 4, 4) poses with pose[k+1] = pose[k] @ inv(T_ego[k]).
    """
    T_ego = _check_last(T_ego, (4, 4), "T_ego")
    if T_ego.ndim != 3:
        raise ValueError(f"T_ego must have shape (N, 4, 4), got {T_ego.shape}")
    poses = [np.eye(4) if start is None else _check_last(start, (4, 4), "start")]
    for T in se3_inverse(T_ego):
        poses.append(poses[-1] @ T)
    return np.stack(poses)


def relative_motions(poses: np.ndarray) -> np.ndarray:
    """Inverse of :func:`chain_trajectory`: (N, 4, 4) poses -> (N-1, 4, 4) with
    T_ego[k] = inv(pose[k+1]) @ pose[k]."""
    poses = _check_last(poses, (4, 4), "poses")
    if poses.ndim != 3 or len(poses) < 1:
        raise ValueError(f"poses must have shape (N, 4, 4), got {poses.shape}")
    return se3_inverse(poses[1:]) @ poses[:-1]
