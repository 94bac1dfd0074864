"""What a roof-mounted lidar can see: occlusion by buildings and vehicles.

The sensor sits `SENSOR_HEIGHT_M` above the ground at the ego's centre and scans
all around it. Its view is cut into `NUM_BEARING_BINS` bearing bins (a lidar's
horizontal resolution, coarsened); each bin keeps what its centre ray meets
first:

- buildings (the city blocks, taller than anything else): the distance to the
  nearest wall along the ray (`building_depth`);
- vehicles: the nearest vehicle (moving or parked) in the bin, and the nearest
  one taller than the sensor (`nearest_occluders`). A vehicle hides what lies
  behind it when the sight line over its roof edge passes above the other's top:
  a van hides the cars behind it, a car hides a child close behind it but not a
  car further back (the sensor looks over it). Only the nearest and the nearest
  tall vehicle of each bin are checked (a lower car behind a nearer, lower car
  is not hidden by the second).

An object's visible share is sampled across its angular extent
(`visible_fraction`); all views are handled at once (`nearest_occluders`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from avplan_jax import host_geometry

SENSOR_HEIGHT_M = 2.0  # roof-mounted lidar
NUM_BEARING_BINS = 360  # 1 degree per bin
SAMPLES_PER_OBJECT = 5  # bearings sampled across an object's silhouette
OCCLUDER_GAP_M = 0.5  # an occluder must be this much nearer than what it hides
_BIN_WIDTH = 2.0 * np.pi / NUM_BEARING_BINS
_NO_OCCLUDER = np.iinfo(np.int64).max
_INDEX_BITS = 32
_DEPTH_SCALE = 64.0  # occluder keys order distances in 1/64 m
# Bin-centre rays over two turns (wall sweeps start in the first turn and span
# less than half of one): direction cosines and the bin each falls in.
_RAY = (np.arange(2 * NUM_BEARING_BINS) + 0.5) * _BIN_WIDTH - np.pi
_RAY_COS = np.cos(_RAY).astype(np.float32)
_RAY_SIN = np.sin(_RAY).astype(np.float32)
_RAY_BIN = (np.arange(2 * NUM_BEARING_BINS) % NUM_BEARING_BINS).astype(np.int32)


def _bin_of(bearing: np.ndarray) -> np.ndarray:
  """Bearing bin (...) int32 of bearings (...) in radians, in [-3 pi, 3 pi)."""
  # Shifted to be positive, truncation is the floor.
  turns = (bearing + np.float32(3.0 * np.pi)) * np.float32(1.0 / _BIN_WIDTH)
  return turns.astype(np.int32) % NUM_BEARING_BINS


def _expand(first: np.ndarray, count: np.ndarray):
  """Runs first[i], first[i] + 1, .. (count[i] values) of items (n,).

  Returns (item (m,), value (m,)) with m = count.sum().
  """
  count = np.maximum(count, 0)
  item = np.repeat(np.arange(len(count), dtype=np.int32), count)
  shift = (first - (np.cumsum(count) - count)).astype(np.int32)
  return item, np.arange(len(item), dtype=np.int32) + shift.take(item)


def building_depth(
    sensor_xy: np.ndarray, buildings: np.ndarray, reach: float
) -> np.ndarray:
  """(V, NUM_BEARING_BINS) float32 distance to the first wall along each bin's
  centre ray from sensors (V, 2); inf where no building is within `reach`.

  Args:
    sensor_xy: (V, 2) sensor positions [m].
    buildings: (NB, 4, 2) convex counter-clockwise footprints [m].
    reach: buildings wholly beyond this distance are left out [m].
  """
  num_views = len(sensor_xy)
  depth = np.full(num_views * NUM_BEARING_BINS, np.inf, np.float32)
  if not len(buildings) or not num_views:
    return depth.reshape(num_views, NUM_BEARING_BINS)
  centre = buildings.mean(axis=1)
  radius = host_geometry.length_np(buildings - centre[:, None]).max(axis=1)
  gap = host_geometry.length_np(sensor_xy[:, None] - centre[None]) - radius
  view, building = np.nonzero(gap < reach)
  # Walls of the nearby buildings, relative to their sensor: (P, 4, 2).
  start = (
      buildings.take(building, axis=0) - sensor_xy.take(view, axis=0)[:, None]
  ).astype(np.float32)
  end = start[:, [1, 2, 3, 0]]
  direction = end - start
  direction /= host_geometry.length_np(direction)[..., None]
  # Perpendicular distance of the wall's line; positive when the wall faces
  # the sensor (it lies left of the counter-clockwise wall direction).
  offset = direction[..., 0] * start[..., 1] - direction[..., 1] * start[..., 0]
  pair, wall = np.nonzero(offset > 1e-4)
  start, end = start[pair, wall], end[pair, wall]
  # Per facing wall: distance, unit normal towards it, first bin, bin count.
  offset, d = offset[pair, wall], direction[pair, wall]
  # A facing wall sweeps clockwise from start to end: bearings [end, start].
  low = np.arctan2(end[:, 1], end[:, 0])
  span = (np.arctan2(start[:, 1], start[:, 0]) - low) % np.float32(2 * np.pi)
  first = np.ceil((low + np.pi) / _BIN_WIDTH - 0.5).astype(np.int32)
  last = np.floor((low + span + np.pi) / _BIN_WIDTH - 0.5).astype(np.int32)
  item, k = _expand(first, last - first + 1)
  # Along a ray at bearing t the wall is offset / cos(t - normal) away.
  cosine = _RAY_COS.take(k) * (-d[:, 1]).take(item) + _RAY_SIN.take(k) * d[
      :, 0
  ].take(item)
  distance = offset.take(item) / np.maximum(cosine, 1e-6)
  cell = (view.take(pair).astype(np.int32) * NUM_BEARING_BINS).take(item) + (
      _RAY_BIN.take(k)
  )
  np.minimum.at(depth, cell, distance)
  return depth.reshape(num_views, NUM_BEARING_BINS)


@dataclasses.dataclass
class Silhouettes:
  """How n objects look from their view's sensor.

  Attributes:
    view: (n,) int64 view index of each object.
    bearing: (n,) direction of the centre from the sensor [rad].
    half_angle: (n,) half the angular width of the box [rad].
    near: (n,) distance of the box's nearest face [m] (at least 0.1 m).
    elevation: (n,) slope (height above the sensor / distance) of the highest
      sight line that still touches the object: over its far roof edge when it
      is lower than the sensor, its near one when taller.
  """

  view: np.ndarray
  bearing: np.ndarray
  half_angle: np.ndarray
  near: np.ndarray
  elevation: np.ndarray


def silhouettes(
    view: np.ndarray, offset_xy: np.ndarray, yaw: np.ndarray, extent: np.ndarray
) -> Silhouettes:
  """Silhouettes of boxes seen from their view's sensor.

  Args:
    view: (n,) view of each box.
    offset_xy: (n, 2) centre relative to the sensor [m].
    yaw: (n,) heading; extent: (n, 3) length, width, height [m].
  """
  rel = offset_xy.astype(np.float32)
  distance = np.hypot(rel[:, 0], rel[:, 1])
  bearing = np.arctan2(rel[:, 1], rel[:, 0])
  relative_yaw = yaw.astype(np.float32) - bearing
  c, s = np.abs(np.cos(relative_yaw)), np.abs(np.sin(relative_yaw))
  extent = extent.astype(np.float32)
  length, width, height = extent[:, 0], extent[:, 1], extent[:, 2]
  depth = 0.5 * (length * c + width * s)  # half the box along the sight line
  across = 0.5 * (length * s + width * c)  # half the box across it
  near = np.maximum(distance - depth, np.float32(0.1))
  rise = height - np.float32(SENSOR_HEIGHT_M)
  elevation = rise / np.where(rise > 0.0, near, distance + depth)
  return Silhouettes(
      view=view,
      bearing=bearing,
      half_angle=np.arctan2(across, near),
      near=near,
      elevation=elevation,
  )


def _subset(sil: Silhouettes, index: np.ndarray) -> Silhouettes:
  return Silhouettes(
      *(
          getattr(sil, f.name).take(index)
          for f in dataclasses.fields(Silhouettes)
      )
  )


def nearest_occluders(
    sil: Silhouettes, occludes: np.ndarray, num_views: int
) -> np.ndarray:
  """(V * NUM_BEARING_BINS,) int64 key of the nearest occluder in each bin.

  A key orders by near distance and holds the object's index (n) in its low
  bits; `_NO_OCCLUDER` where no occluder covers the bin.

  Views are (frame, scene) cells numbered 0..V-1; everything is vectorised over
  the objects of all views at once (scatter-min into (V, NUM_BEARING_BINS)
  tables).

  Args:
    sil: silhouettes of n objects.
    occludes: (n,) bool the object can hide others.
    num_views: V.
  """
  table = np.full(num_views * NUM_BEARING_BINS, _NO_OCCLUDER, np.int64)
  index = np.flatnonzero(occludes)
  if not len(index):
    return table
  bearing, half = sil.bearing.take(index), sil.half_angle.take(index)
  first = np.floor((bearing - half + np.pi) / _BIN_WIDTH).astype(np.int32)
  last = np.floor((bearing + half + np.pi) / _BIN_WIDTH).astype(np.int32)
  count = np.minimum(last - first + 1, NUM_BEARING_BINS)
  item, k = _expand(first, count)
  key = (
      np.round(sil.near.take(index) * _DEPTH_SCALE).astype(np.int64)
      << _INDEX_BITS
  ) | index
  cell = (sil.view.take(index) * NUM_BEARING_BINS).take(
      item
  ) + k % NUM_BEARING_BINS
  np.minimum.at(table, cell, key.take(item))
  return table


def _row_counts(mask: np.ndarray) -> np.ndarray:
  """(n,) int64 true entries in each row of mask (n, k), added column by
  column: numpy reduces a short last axis several times slower."""
  count = mask[:, 0].astype(np.int64)
  for k in range(1, mask.shape[1]):
    count += mask[:, k]
  return count


def visible_fraction(
    sil: Silhouettes, walls: np.ndarray, occludes: np.ndarray
) -> np.ndarray:
  """(n,) share of each object's sampled bearings that the sensor sees.

  An object is sampled at `SAMPLES_PER_OBJECT` bearings across its angular
  extent (`visible_fraction`): 0 visible samples is fully hidden, all is in the
  open.

  Args:
    sil: silhouettes of n objects (all objects of their views that may be
      seen or may hide another).
    walls: (V, NUM_BEARING_BINS) `building_depth` of their views.
    occludes: (n,) bool the object is a vehicle that can hide others.
  """
  spread = np.linspace(-1.0, 1.0, SAMPLES_PER_OBJECT, dtype=np.float32)
  samples = sil.bearing[:, None] + sil.half_angle[:, None] * spread
  cell = sil.view[:, None] * NUM_BEARING_BINS + _bin_of(samples)  # (n, M)
  seen = sil.near[:, None] <= walls.reshape(-1).take(cell)
  # What walls hide entirely neither shows nor hides anything: vehicles are
  # checked among the rest only.
  rest = np.flatnonzero(_row_counts(seen))
  sub, cell, seen_rest = _subset(sil, rest), cell[rest], seen[rest]
  near, elevation = sub.near[:, None], sub.elevation[:, None]
  occludes = occludes.take(rest)
  self_index = np.arange(len(rest), dtype=np.int64)[:, None]
  for mask in (occludes, occludes & (sub.elevation > 0.0)):  # nearest, tall
    key = nearest_occluders(sub, mask, len(walls)).take(cell)
    other = np.where(
        key != _NO_OCCLUDER, key & ((1 << _INDEX_BITS) - 1), self_index
    )
    seen_rest &= ~(
        (other != self_index)
        & (sub.near.take(other) + OCCLUDER_GAP_M < near)
        & (sub.elevation.take(other) >= elevation)
    )
  fraction = np.zeros(len(sil.near), np.float32)
  fraction[rest] = _row_counts(seen_rest) / seen_rest.shape[1]
  return fraction
