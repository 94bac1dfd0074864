"""Planar geometry for host (numpy) code: vector lengths and box corners.

The numpy twins of `geometry`'s jnp functions, for code that runs on the host
without JAX: the synthetic world, figures. Kept in a module of their own so
that importing them does not import JAX (the synthetic generator starts
without it; issue 32).
"""

from __future__ import annotations

import numpy as np

_UNIT_CORNERS = np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]])


def length_np(vectors: np.ndarray) -> np.ndarray:
  """Host (numpy) lengths (...) of planar vectors (..., 2).

  Bit for bit `np.linalg.norm(vectors, axis=-1)` (the square root of x * x +
  y * y), several times faster: numpy reduces a length-2 axis slowly.
  """
  x, y = vectors[..., 0], vectors[..., 1]
  return np.sqrt(x * x + y * y)


def box_corners_np(
    xy: np.ndarray, yaw: np.ndarray, length: np.ndarray, width: np.ndarray
) -> np.ndarray:
  """Host (numpy, float64) corners (..., 4, 2) of boxes centred at xy (..., 2),
  heading yaw (...), in the order of `geometry.box_corners`."""
  local = _UNIT_CORNERS * np.stack([length, width], -1)[..., None, :]
  c, s = np.cos(yaw)[..., None], np.sin(yaw)[..., None]
  x, y = local[..., 0], local[..., 1]
  return np.stack([c * x - s * y, s * x + c * y], -1) + xy[..., None, :]
