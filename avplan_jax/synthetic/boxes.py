"""Oriented boxes in the plane: a separating-axis overlap test.

Used to check that simulated road users never overlap (tests, statistics).
"""

from __future__ import annotations

import numpy as np
from scipy import spatial

from avplan_jax import geometry


def _projections(corners: np.ndarray, axes: np.ndarray):
  """Min and max of corners (..., 4, 2) projected on axes (..., K, 2): (..., K)."""
  dots = np.einsum("...cd,...kd->...kc", corners, axes)
  return dots.min(axis=-1), dots.max(axis=-1)


def boxes_overlap(
    corners_a: np.ndarray, corners_b: np.ndarray, margin: float = 0.0
) -> np.ndarray:
  """(...) bool: boxes (..., 4, 2) overlap by more than `margin` [m] on every axis.

  Separating-axis theorem: two convex boxes are disjoint iff their projections
  are disjoint on one of the four edge normals.
  """

  def normals(corners):
    edges = corners[..., [1, 2], :] - corners[..., [0, 1], :]
    length = np.linalg.norm(edges, axis=-1, keepdims=True)
    return edges / np.maximum(length, 1e-9)

  axes = np.concatenate([normals(corners_a), normals(corners_b)], axis=-2)
  a_min, a_max = _projections(corners_a, axes)
  b_min, b_max = _projections(corners_b, axes)
  overlap = np.minimum(a_max, b_max) - np.maximum(a_min, b_min)
  return (overlap > margin).all(axis=-1)


def overlapping_pairs(
    xy: np.ndarray,
    yaw: np.ndarray,
    length: np.ndarray,
    width: np.ndarray,
    margin: float = 0.0,
) -> np.ndarray:
  """(k, 2) index pairs i < j of overlapping boxes among n boxes (n,) arrays."""
  if len(xy) < 2:
    return np.zeros((0, 2), np.int64)
  reach = float(np.hypot(length, width).max())
  pairs = spatial.cKDTree(xy).query_pairs(reach, output_type="ndarray")
  if len(pairs) == 0:
    return np.zeros((0, 2), np.int64)
  corners = geometry.box_corners_np(xy, yaw, length, width)
  hit = boxes_overlap(corners[pairs[:, 0]], corners[pairs[:, 1]], margin)
  return pairs[hit]
