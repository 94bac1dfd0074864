"""Pixel-centre sampling of convex shapes: rows covered as runs per column.

The cheap alternative to `raster_scanline`'s exact coverage, for shapes at least
one pixel wide (the map: lane quads, boundary lines, crosswalks). Coordinates
and pixel centres are `raster_scanline`'s (l5kit's): pixel (row, col) has its
centre at (u, v) = (col, row). A pixel is fully covered when its centre is
inside the shape (centres within `EDGE_TOLERANCE_PX` of an edge count as
inside, so geometry aligned with the pixel grid samples the same way on every
backend), else not at all.

Why no shape at least 1 px wide vanishes: `polygon_runs`; how the runs enter
`raster_scanline`'s image (2 entries per shape and column): `_scan_columns`.
"""

from __future__ import annotations

import jax.numpy as jnp

from avplan_jax.pipeline.raster import raster_windows
from avplan_jax.pipeline.raster.raster_scanline import (
    Polygons,
    Rectangles,
    next_vertices,
    one_shape_axis,
)

# Centres this close to an edge [px] count as inside (a closed polygon, robustly).
EDGE_TOLERANCE_PX = 1e-3
# Twice the area [px^2] below which a polygon is treated as degenerate (empty).
_MIN_DOUBLE_AREA_PX2 = 1e-6
# A unit direction component below this counts as zero: the edge is parallel to
# the columns and bounds u, not v (1e-12 rad is far below a pixel's width).
_PARALLEL_COMPONENT = 1e-12


def window_columns(max_extent_px: float) -> int:
  """Columns K a window needs to hold any shape at most `max_extent_px` wide.

  A shape whose u-range has width w holds at most floor(w) + 1 column centres.
  """
  return int(max_extent_px) + 1


def _first_column(u_min, width):
  """(...) int32 first column whose centre is at or right of u_min.

  Windows start at the image's left edge at the earliest (the clip also keeps
  far-away shapes' columns within int32).
  """
  u_min = jnp.clip(u_min, -1.0, width + 1.0)
  return jnp.maximum(jnp.ceil(u_min - EDGE_TOLERANCE_PX).astype(jnp.int32), 0)


def _scan_columns(
    column_rows,
    first_column,
    channel,
    num_columns: int,
    raster_size: tuple[int, int],
    num_channels: int,
    last_offset=None,
):
  """Run entries of shapes, window column by window column.

  A `lax.scan` over the K window columns rather than one (..., K) expression:
  XLA's CPU backend would fuse the per-shape set-up into the per-column
  arithmetic and redo it for every column (several times slower).

  How it works: a convex polygon meets the vertical line through a column's
  centres in one interval, so it covers one run of rows per column. Each shape
  is evaluated on the K columns starting at its leftmost one, giving a (start,
  stop) row run per column: a step of the column's first differences
  (+COVERAGE_SCALE at start, -COVERAGE_SCALE at stop), which
  `raster_scanline.coverage` enters into its second-difference image as 4
  entries, so runs and exact coverage share one image and one pass of sums.
  Cost: 4 entries per shape and column, instead of 6 per edge and column for
  coverage (about 6x fewer for a quad).

  Args:
    column_rows: maps the window column k () float32 to the (start, stop)
      rows (...) int32 each shape covers there (start >= stop: none).
    first_column: (...) int32 first column of each shape's window.
    channel: (...) int32 channel of each shape; outside [0, C) drops it.
    num_columns: static K.
    raster_size: static (W, H).
    num_channels: static C.
    last_offset: (...) float32, the largest window column k at which each
      shape can cover a row: the scan skips the columns right of every drawn
      shape (`raster_windows`); None evaluates all K.

  Returns:
    (starts, stops): two (K * prod(...),) int32 arrays of flat indices into an
    (H, W, C) array (row-major) where runs of rows start and stop; entries to
    drop point one past its end (so does a stop on the last row).
  """
  width, height = raster_size
  size = height * width * num_channels
  channel_ok = (channel >= 0) & (channel < num_channels)

  def column_entries(k):
    column = first_column + k
    start, stop = column_rows(k.astype(jnp.float32))
    keep = (start < stop) & channel_ok & (column >= 0) & (column < width)
    pixel = column * num_channels + channel

    def flat(row):
      return jnp.where(
          keep & (row < height), row * (width * num_channels) + pixel, size
      )

    return flat(start), flat(stop)

  needed = None
  if last_offset is not None:
    needed = raster_windows.columns_needed(
        last_offset, channel_ok & (first_column < width), num_columns
    )
  starts, stops = raster_windows.scan_window(
      column_entries, num_columns, needed, (size, size)
  )
  return starts.reshape(-1), stops.reshape(-1)


def _row_range(v_low, v_high, inside, height):
  """(start, stop) rows whose centres lie in [v_low, v_high], where `inside`."""
  v_low = jnp.clip(v_low, -1.0, height + 1.0)
  v_high = jnp.clip(v_high, -1.0, height + 1.0)
  start = jnp.maximum(jnp.ceil(v_low).astype(jnp.int32), 0)
  stop = jnp.minimum(jnp.floor(v_high).astype(jnp.int32) + 1, height)
  return start, jnp.where(inside, stop, start)


def rectangle_runs(
    rectangles: Rectangles,
    num_columns: int,
    raster_size: tuple[int, int],
    num_channels: int,
    fitted: bool = False,
):
  """Run entries of oriented rectangles on windows of K columns.

  Args:
    rectangles: `raster_scanline.Rectangles` (...).
    num_columns: K, static (see `window_columns`); a rectangle wider than K
      columns is cut at its K-th column (it never draws outside itself).
    raster_size: static (W, H) of the image; runs are clipped to it.
    num_channels: static C.
    fitted: static; skip the window columns right of every drawn shape
      (`raster_windows`: the same runs, less work when shapes are narrower
      than the window; for unbatched calls, not under `vmap`).

  Returns:
    (starts, stops) for `raster_scanline.coverage` (see `_scan_columns`).
    Cost O(K) per rectangle.
  """
  rectangles = one_shape_axis(rectangles)
  centre, half_extent = rectangles.centre, rectangles.half_extent
  a_u, a_v = rectangles.direction[..., 0], rectangles.direction[..., 1]
  half_length = half_extent[..., 0] + EDGE_TOLERANCE_PX
  half_width = half_extent[..., 1] + EDGE_TOLERANCE_PX
  half_span = half_extent[..., 0] * jnp.abs(a_u) + half_extent[
      ..., 1
  ] * jnp.abs(a_v)
  first_column = _first_column(centre[..., 0] - half_span, raster_size[0])
  # du: column centre minus rectangle centre. The rectangle is the overlap of
  # two slabs, |a . d| <= half_length and |n . d| <= half_width (n = a turned
  # by 90 degrees); on a column each slab allows dv in slope * du +- reach. A
  # slab whose axis is parallel to the columns bounds u only (checked below).
  du_first = first_column.astype(jnp.float32) - centre[..., 0]

  def slab(along_u, along_v, half):
    parallel = jnp.abs(along_v) <= _PARALLEL_COMPONENT
    inverse = 1.0 / jnp.where(parallel, 1.0, along_v)
    return (
        jnp.where(parallel, 0.0, -along_u * inverse),
        jnp.where(parallel, jnp.inf, half * jnp.abs(inverse)),
    )

  slope_1, reach_1 = slab(a_u, a_v, half_length)
  slope_2, reach_2 = slab(-a_v, a_u, half_width)
  v_centre = centre[..., 1]
  u_reach = half_span + EDGE_TOLERANCE_PX

  def column_rows(k):
    du = du_first + k
    v_low = v_centre + jnp.maximum(
        slope_1 * du - reach_1, slope_2 * du - reach_2
    )
    v_high = v_centre + jnp.minimum(
        slope_1 * du + reach_1, slope_2 * du + reach_2
    )
    return _row_range(v_low, v_high, jnp.abs(du) <= u_reach, raster_size[1])

  return _scan_columns(
      column_rows,
      first_column,
      rectangles.channel,
      num_columns,
      raster_size,
      num_channels,
      # |du_first + k| <= u_reach holds up to k = u_reach - du_first.
      last_offset=u_reach - du_first if fitted else None,
  )


def polygon_runs(
    polygons: Polygons,
    num_columns: int,
    raster_size: tuple[int, int],
    num_channels: int,
    fitted: bool = False,
):
  """Run entries of convex polygons on windows of K columns.

  Why no such shape vanishes: a convex shape whose width across every direction
  is at least 1 px meets each vertical line u = col it crosses in a segment at
  least 1 px long (the segment's length is at least the shape's width), so the
  segment holds a pixel centre, and likewise along rows. Lane quads (metres
  wide) and crosswalks are far wider; a boundary line of
  `lane_line_width_px` >= 1 is a rectangle that wide, so it lights at least one pixel in every column
  (and, if steep, every row) it crosses. Thinner or smaller shapes can fall
  between the centres: boxes (pedestrians, far agents) therefore keep exact
  coverage.

  Args:
    polygons: `raster_scanline.Polygons` (...) of V vertices, either winding;
      each must be convex (a non-convex one draws the intersection of its edge
      half-planes). One with fewer than 3 valid vertices or no area draws
      nothing.
    num_columns: K, static (see `window_columns`); a polygon wider than K
      columns is cut at its K-th column (it never draws outside itself).
    raster_size: static (W, H) of the image; runs are clipped to it.
    num_channels: static C.
    fitted: static; skip the window columns right of every drawn shape
      (`raster_windows`: the same runs, less work when shapes are narrower
      than the window; for unbatched calls, not under `vmap`).

  Returns:
    (starts, stops) for `raster_scanline.coverage` (see `_scan_columns`).
    Cost O(K * V) per polygon.
  """
  polygons = one_shape_axis(polygons)
  vertices, vertex_valid = polygons.vertices, polygons.vertex_valid
  u_min = jnp.min(jnp.where(vertex_valid, vertices[..., 0], jnp.inf), axis=-1)
  u_max = jnp.max(jnp.where(vertex_valid, vertices[..., 0], -jnp.inf), axis=-1)
  first_column = _first_column(u_min, raster_size[0])
  # Vertices relative to the window's first column centre: column k is u = k.
  origin = first_column.astype(jnp.float32)
  local = (
      vertices - jnp.stack([origin, jnp.zeros_like(origin)], -1)[..., None, :]
  )
  ends = next_vertices(local, vertex_valid)
  edge = ends - local
  # The sign of the shoelace sum over the valid edges is the winding.
  cross = local[..., 0] * ends[..., 1] - ends[..., 0] * local[..., 1]
  double_area = jnp.where(vertex_valid, cross, 0.0).sum(axis=-1)
  usable = (vertex_valid.sum(axis=-1) >= 3) & (
      jnp.abs(double_area) > _MIN_DOUBLE_AREA_PX2
  )
  # Outward normal n (any length): inside is n . p <= n . start + tol * |n|;
  # solved for v on column k it is a line in k, an upper bound when n_v > 0
  # and a lower bound when n_v < 0. Edges parallel to the columns bound u.
  winding = jnp.sign(double_area)[..., None]
  n_u, n_v = winding * edge[..., 1], -winding * edge[..., 0]
  length = jnp.hypot(n_u, n_v)
  offset = (
      n_u * local[..., 0] + n_v * local[..., 1] + EDGE_TOLERANCE_PX * length
  )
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

  return _scan_columns(
      column_rows,
      first_column,
      polygons.channel,
      num_columns,
      raster_size,
      num_channels,
      last_offset=jnp.where(usable, u_last, -jnp.inf) if fitted else None,
  )
