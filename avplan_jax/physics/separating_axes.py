"""Overlap of oriented boxes in the plane by the separating-axis theorem.

A box is a pose (x, y, yaw) of its centre and an extent (length along the
heading, width across it). Two convex polygons are disjoint iff their
projections onto one of their edge normals are disjoint; for two rectangles
those are the four box axes.

Shapes: poses (..., 3) and extents (..., 2), broadcast together; `xp` is numpy
or jax.numpy.
"""

from __future__ import annotations


def box_axes(yaw, *, xp):
  """(...,) yaw -> (..., 2, 2) unit axes (heading, left normal) of a box."""
  c, s = xp.cos(yaw), xp.sin(yaw)
  heading = xp.stack([c, s], -1)
  left = xp.stack([-s, c], -1)
  return xp.stack([heading, left], -2)


def penetration_depth(pose_a, extent_a, pose_b, extent_b, *, xp):
  """Smallest projection overlap of two oriented boxes over the four axes.

  It is > 0 iff the boxes overlap, and it ranks simultaneous collisions.

  Args:
    pose_a: (..., 3) first box pose.
    extent_a: (..., 2) first box (length, width).
    pose_b: (..., 3) second box pose, broadcastable against pose_a.
    extent_b: (..., 2) second box extent.
    xp: numpy or jax.numpy.

  Returns:
    (...) depth [m]: > 0 iff the boxes overlap with positive area, 0 when they
    touch, < 0 (minus the widest gap over the axes) when apart.
  """
  axes_a, axes_b = box_axes(pose_a[..., 2], xp=xp), box_axes(
      pose_b[..., 2], xp=xp
  )
  axes = xp.concatenate(xp.broadcast_arrays(axes_a, axes_b), -2)  # (..., 4, 2)

  def radius(box_axes_, extent):
    # Half-extent of a box projected onto each candidate axis: (..., 4).
    along = xp.abs(
        xp.sum(axes[..., :, None, :] * box_axes_[..., None, :, :], -1)
    )
    return xp.sum(along * 0.5 * extent[..., None, :], -1)

  centre_offset = (pose_b[..., :2] - pose_a[..., :2])[..., None, :]
  centre_gap = xp.abs(xp.sum(axes * centre_offset, -1))
  overlap = radius(axes_a, extent_a) + radius(axes_b, extent_b) - centre_gap
  return overlap.min(-1)


def boxes_overlap(pose_a, extent_a, pose_b, extent_b, *, xp, margin=0.0):
  """(...) bool: the boxes overlap by more than `margin` [m] on every axis.

  Shapes as in `penetration_depth`. With margin 0 that is: they share a region
  of positive area. Boxes that only touch (projections meeting at a single
  value on some axis, i.e. contact along an edge or at a corner) do NOT
  overlap: contact of zero area is not a crash and float round-off makes it
  unobservable anyway.
  """
  return penetration_depth(pose_a, extent_a, pose_b, extent_b, xp=xp) > margin
