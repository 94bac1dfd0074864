"""Scanline rasterization of convex polygons on fixed-size column windows.

Coordinates here are continuous *pixel* coordinates (u, v): u grows with the
column, v with the row, and pixel (row, col) has its centre at (col + 0.5,
row + 0.5). A pixel is covered by a polygon when its centre is inside it (centres
within `EDGE_TOLERANCE_PX` of an edge count as inside, so geometry aligned with
the pixel grid rasterizes the same way on every backend).

How it works, and why it scales: a convex polygon meets the vertical line through
a column's centres in one interval, so it covers one run of rows per column. Each
polygon is evaluated only on the K columns starting at its leftmost one (K from
the largest polygon expected), giving a (start, stop) row run per column. A run
becomes two entries of a *difference image* (+1 at (start, col), -1 at
(stop, col)); after all polygons have been added, a running sum down the rows
gives how many polygons cover each pixel. The cost is O(K * V) per polygon of V
vertices plus one pass over the image per channel, instead of O(H * W) per
polygon, and overlapping polygons need no ordering. Rectangles (boxes, line
segments) have a cheaper path than general polygons.

Counts are kept in int8 (the image pass is memory bound) and so are exact modulo
256: a pixel would read as uncovered only if a multiple of 256 polygons of one
channel covered it.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp

# Centres this close to an edge [px] count as inside (a closed polygon, robustly).
EDGE_TOLERANCE_PX = 1e-3
# Twice the area [px^2] below which a polygon is treated as degenerate (empty).
_MIN_DOUBLE_AREA_PX2 = 1e-6
# A unit direction component below this counts as zero: the edge is parallel to
# the columns and bounds u, not v (1e-12 rad is far below a pixel's width).
_PARALLEL_COMPONENT = 1e-12
# Rows in a block of the running sum (see `_running_sum_over_rows`).
_SUM_BLOCK_ROWS = 16


class Rectangles(NamedTuple):
  """Oriented rectangles to draw, in pixel coordinates.

  Attributes:
    centre: (..., 2) centres (u, v) [px].
    direction: (..., 2) unit vector of the length axis in pixel axes (v down).
    half_extent: (..., 2) half (length, width) [px].
    channel: (...) int32 channel, outside [0, C) (e.g. -1) to draw nothing.
  """

  centre: jnp.ndarray
  direction: jnp.ndarray
  half_extent: jnp.ndarray
  channel: jnp.ndarray


class Polygons(NamedTuple):
  """Convex polygons to draw, in pixel coordinates.

  Attributes:
    vertices: (..., V, 2) vertices (u, v) [px], either winding.
    vertex_valid: (..., V) bool prefix (closing back to the first vertex).
    channel: (...) int32 channel, outside [0, C) (e.g. -1) to draw nothing.
  """

  vertices: jnp.ndarray
  vertex_valid: jnp.ndarray
  channel: jnp.ndarray


def window_columns(max_extent_px: float) -> int:
  """Columns K a window needs to hold any polygon at most `max_extent_px` wide.

  A polygon whose u-range has width w holds at most floor(w) + 1 column centres.
  """
  return int(max_extent_px) + 1


def _first_column(u_min):
  """(...) int32 first column whose centre is at or right of u_min (...)."""
  return jnp.ceil(u_min - 0.5 - EDGE_TOLERANCE_PX).astype(jnp.int32)


def _scan_columns(column_rows, first_column, channel, num_columns: int,
                  raster_size: tuple[int, int], num_channels: int):
  """Difference-image entries of shapes, window column by window column.

  A `lax.scan` over the K window columns rather than one (..., K) expression:
  XLA's CPU backend would fuse the per-shape set-up into the per-column
  arithmetic and redo it for every column (several times slower).

  Args:
    column_rows: maps the window column k () float32 to the (start, stop)
      rows (...) int32 each shape covers there (start >= stop: none).
    first_column: (...) int32 first column of each shape's window.
    channel: (...) int32 channel of each shape; outside [0, C) drops it.
    num_columns: static K.
    raster_size: static (W, H).
    num_channels: static C.

  Returns:
    (starts, stops): two (K * prod(...),) int32 arrays of flat indices into an
    (H, W, C) array (row-major) where runs of rows start (+1) and stop (-1);
    entries to drop point one past its end (so does a stop on the last row).
  """
  width, height = raster_size
  size = height * width * num_channels
  channel_ok = (channel >= 0) & (channel < num_channels)

  def step(carry, k):
    column = first_column + k
    start, stop = column_rows(k.astype(jnp.float32))
    keep = (start < stop) & channel_ok & (column >= 0) & (column < width)
    pixel = column * num_channels + channel

    def flat(row):
      return jnp.where(keep, row * (width * num_channels) + pixel, size)

    return carry, (flat(start), flat(stop))

  _, (starts, stops) = jax.lax.scan(
      step, None, jnp.arange(num_columns, dtype=jnp.int32))
  return starts.reshape(-1), stops.reshape(-1)


def _row_range(v_low, v_high, inside, height):
  """(start, stop) rows whose centres lie in [v_low, v_high], where `inside`."""
  v_low = jnp.clip(v_low, -1.0, height + 1.0)
  v_high = jnp.clip(v_high, -1.0, height + 1.0)
  start = jnp.maximum(jnp.ceil(v_low - 0.5).astype(jnp.int32), 0)
  stop = jnp.minimum(jnp.floor(v_high - 0.5).astype(jnp.int32) + 1, height)
  return start, jnp.where(inside, stop, start)


def rectangle_differences(rectangles: Rectangles, num_columns: int,
                          raster_size: tuple[int, int], num_channels: int):
  """Difference-image entries of oriented rectangles on windows of K columns.

  Args:
    rectangles: `Rectangles` (...).
    num_columns: K, static; a rectangle wider than K columns is cut at its K-th
      column (it never draws outside itself).
    raster_size: static (W, H) of the image; runs are clipped to it.
    num_channels: static C.

  Returns:
    (starts, stops) for `coverage_counts` (see `_scan_columns`). Cost O(K) per
    rectangle.
  """
  centre, half_extent = rectangles.centre, rectangles.half_extent
  a_u, a_v = rectangles.direction[..., 0], rectangles.direction[..., 1]
  half_length = half_extent[..., 0] + EDGE_TOLERANCE_PX
  half_width = half_extent[..., 1] + EDGE_TOLERANCE_PX
  half_span = half_extent[..., 0] * jnp.abs(a_u) + half_extent[..., 1] * jnp.abs(
      a_v)
  # Windows start at the image's left edge at the earliest (the clip also
  # keeps far-away shapes' columns within int32).
  first_column = _first_column(
      jnp.clip(centre[..., 0] - half_span, -1.0, raster_size[0] + 1.0))
  # du: column centre minus rectangle centre. The rectangle is the overlap of
  # two slabs, |a . d| <= half_length and |n . d| <= half_width (n = a turned
  # by 90 degrees); on a column each slab allows dv in slope * du +- reach. A
  # slab whose axis is parallel to the columns bounds u only (checked below).
  du_first = first_column.astype(jnp.float32) + 0.5 - centre[..., 0]

  def slab(along_u, along_v, half):
    parallel = jnp.abs(along_v) <= _PARALLEL_COMPONENT
    inverse = 1.0 / jnp.where(parallel, 1.0, along_v)
    return (jnp.where(parallel, 0.0, -along_u * inverse),
            jnp.where(parallel, jnp.inf, half * jnp.abs(inverse)))

  slope_1, reach_1 = slab(a_u, a_v, half_length)
  slope_2, reach_2 = slab(-a_v, a_u, half_width)
  v_centre = centre[..., 1]
  u_reach = half_span + EDGE_TOLERANCE_PX

  def column_rows(k):
    du = du_first + k
    v_low = v_centre + jnp.maximum(slope_1 * du - reach_1, slope_2 * du - reach_2)
    v_high = v_centre + jnp.minimum(slope_1 * du + reach_1,
                                    slope_2 * du + reach_2)
    return _row_range(v_low, v_high, jnp.abs(du) <= u_reach, raster_size[1])

  return _scan_columns(column_rows, first_column, rectangles.channel,
                       num_columns, raster_size, num_channels)


def _next_vertices(vertices, vertex_valid):
  """(..., V, 2) the vertex each edge ends at: the next valid one, else the first."""
  following = jnp.roll(vertices, -1, axis=-2)
  following_valid = jnp.roll(vertex_valid, -1, axis=-1)
  following_valid = following_valid.at[..., -1].set(False)
  return jnp.where(following_valid[..., None], following, vertices[..., :1, :])


def polygon_differences(polygons: Polygons, num_columns: int,
                        raster_size: tuple[int, int], num_channels: int):
  """Difference-image entries of convex polygons on windows of K columns.

  Args:
    polygons: `Polygons` (...) of V vertices, either winding; each must be
      convex (a non-convex one draws the intersection of its edge half-planes).
      A polygon with fewer than 3 valid vertices or no area draws nothing.
    num_columns: K, static; a polygon wider than K columns is cut at its K-th
      column (it never draws outside itself).
    raster_size: static (W, H) of the image; runs are clipped to it.
    num_channels: static C.

  Returns:
    (starts, stops) for `coverage_counts` (see `_scan_columns`). Cost
    O(K * V) per polygon.
  """
  vertices, vertex_valid = polygons.vertices, polygons.vertex_valid
  width = raster_size[0]
  u_min = jnp.min(jnp.where(vertex_valid, vertices[..., 0], jnp.inf), axis=-1)
  u_max = jnp.max(jnp.where(vertex_valid, vertices[..., 0], -jnp.inf), axis=-1)
  # Windows start at the image's left edge at the earliest (the clip also
  # keeps unusable polygons' columns within int32).
  first_column = _first_column(jnp.clip(u_min, -1.0, width + 1.0))
  # Vertices relative to the window's first column centre: column k is u = k.
  origin = first_column.astype(jnp.float32) + 0.5
  local = vertices - jnp.stack([origin, jnp.zeros_like(origin)], -1)[..., None, :]
  ends = _next_vertices(local, vertex_valid)
  edge = ends - local
  # The sign of the shoelace sum over the valid edges is the winding.
  cross = local[..., 0] * ends[..., 1] - ends[..., 0] * local[..., 1]
  double_area = jnp.where(vertex_valid, cross, 0.0).sum(axis=-1)
  usable = ((vertex_valid.sum(axis=-1) >= 3)
            & (jnp.abs(double_area) > _MIN_DOUBLE_AREA_PX2))
  # Outward normal n (any length): inside is n . p <= n . start + tol * |n|;
  # solved for v on column k it is a line in k, an upper bound when n_v > 0
  # and a lower bound when n_v < 0. Edges parallel to the columns bound u.
  winding = jnp.sign(double_area)[..., None]
  n_u, n_v = winding * edge[..., 1], -winding * edge[..., 0]
  length = jnp.hypot(n_u, n_v)
  offset = (n_u * local[..., 0] + n_v * local[..., 1]
            + EDGE_TOLERANCE_PX * length)
  bounds_high = vertex_valid & (n_v > _PARALLEL_COMPONENT * length)
  bounds_low = vertex_valid & (n_v < -_PARALLEL_COMPONENT * length)
  inverse = 1.0 / jnp.where(bounds_high | bounds_low, n_v, 1.0)
  intercept, slope = offset * inverse, -n_u * inverse
  # Edges that do not bound a side get the neutral line +-inf + 0 * k there.
  # Edge axis first, so that each edge's coefficients are contiguous.
  def edge_major(x):
    return jnp.moveaxis(x, -1, 0)

  high_intercept = edge_major(jnp.where(bounds_high, intercept, jnp.inf))
  high_slope = edge_major(jnp.where(bounds_high, slope, 0.0))
  low_intercept = edge_major(jnp.where(bounds_low, intercept, -jnp.inf))
  low_slope = edge_major(jnp.where(bounds_low, slope, 0.0))
  u_last = u_max - origin + EDGE_TOLERANCE_PX

  def column_rows(k):
    v_high = high_intercept[0] + high_slope[0] * k
    v_low = low_intercept[0] + low_slope[0] * k
    for e in range(1, vertices.shape[-2]):
      v_high = jnp.minimum(v_high, high_intercept[e] + high_slope[e] * k)
      v_low = jnp.maximum(v_low, low_intercept[e] + low_slope[e] * k)
    return _row_range(v_low, v_high, usable & (k <= u_last), raster_size[1])

  return _scan_columns(column_rows, first_column, polygons.channel,
                       num_columns, raster_size, num_channels)


def coverage_counts(differences: Sequence[jnp.ndarray],
                    raster_size: tuple[int, int], num_channels: int):
  """Sums difference entries into per-pixel coverage counts.

  Args:
    differences: (starts, stops) pairs from `rectangle_differences` /
      `polygon_differences`, one per kind of shape.
    raster_size: static (W, H).
    num_channels: static C.

  Returns:
    (H, W, C) int8: how many runs cover each pixel, modulo 256 (nonzero =
    covered, see the module docstring).
  """
  width, height = raster_size
  image = jnp.zeros((height * width * num_channels,), jnp.int8)
  for starts, stops in differences:
    image = image.at[starts].add(jnp.int8(1), mode="drop")
    image = image.at[stops].add(jnp.int8(-1), mode="drop")
  image = image.reshape(height, width * num_channels)
  return _running_sum_over_rows(image).reshape(height, width, num_channels)


def _running_sum_over_rows(table):
  """Inclusive cumulative sum of (H, X) int8 along H, in blocks of rows.

  XLA's CPU cumsum is several passes over the array; summing inside blocks of
  `_SUM_BLOCK_ROWS` rows (an unrolled chain that fuses into one pass) and then
  adding each block's offset is about as fast as copying the array.
  """
  height, columns = table.shape
  block = _SUM_BLOCK_ROWS
  padded = -(-height // block) * block
  table = jnp.pad(table, ((0, padded - height), (0, 0)))
  blocks = table.reshape(padded // block, block, columns)
  partial = [blocks[:, 0]]
  for row in range(1, block):
    partial.append(partial[-1] + blocks[:, row])
  within = jnp.stack(partial, axis=1)  # (B, block, X)
  totals = within[:, -1]
  offsets = jnp.cumsum(totals, axis=0) - totals  # (B, X), B is small
  return (within + offsets[:, None]).reshape(padded, columns)[:height]
