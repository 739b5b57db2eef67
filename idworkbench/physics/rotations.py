"""Rotations as rotation vectors, written so they accept complex arguments.

The stiffness matrix is found by perturbing the configuration along the imaginary axis
(the complex-step derivative, see :mod:`idworkbench.physics.equilibrium`). That needs every
function on the way to be analytic: no ``abs``, no ``np.linalg.norm``; magnitudes are
``sqrt(v . v)`` and small angles use Taylor series, which are analytic at zero.
"""

from __future__ import annotations

import numpy as np

_SMALL = 1e-6  # |theta|^2 below which the series are used (truncation error < 1e-25)


def hat(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix: ``hat(v) @ w == cross(v, w)``; works on stacks (..., 3)."""
    z = np.zeros_like(v[..., 0])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1),
                     np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def rotation(v: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (Rodrigues' formula), shape (..., 3, 3)."""
    v = np.asarray(v)
    t = np.sum(v * v, axis=-1)
    small = np.abs(t) < _SMALL
    safe = np.where(small, 1.0, t)
    theta = np.sqrt(safe)
    a = np.where(small, 1 - t / 6 + t * t / 120 - t ** 3 / 5040, np.sin(theta) / theta)
    b = np.where(small, 0.5 - t / 24 + t * t / 720 - t ** 3 / 40320, (1 - np.cos(theta)) / safe)
    k = hat(v)
    eye = np.broadcast_to(np.eye(3), k.shape)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def rotation_vector(r: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix (angles below pi/2), shape (..., 3)."""
    r = np.asarray(r)
    s = 0.5 * np.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0],
                        r[..., 1, 0] - r[..., 0, 1]], -1)       # sin(theta) * axis
    x2 = np.sum(s * s, axis=-1)
    small = np.abs(x2) < _SMALL
    safe = np.where(small, 1.0, x2)
    root = np.sqrt(safe)
    # arcsin(x) / x, its series in x^2 near zero
    ratio = np.where(small, 1 + x2 / 6 + 3 * x2 ** 2 / 40 + 5 * x2 ** 3 / 112 + 35 * x2 ** 4 / 1152,
                     np.arcsin(root) / root)
    return s * ratio[..., None]
