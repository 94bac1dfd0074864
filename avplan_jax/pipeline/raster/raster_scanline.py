"""Exact area coverage of polygons on fixed-size column windows.

Coordinates here are l5kit's raster coordinates (u, v): u grows with the
column, v with the row, and, as in l5kit (cv2), pixel (row, col) has its centre
at (u, v) = (col, row): it is the square [col - 1/2, col + 1/2] x [row - 1/2,
row + 1/2]. Each pixel gets the fraction of its area inside the shape (its
coverage), so a shape smaller than a pixel still shows, with its area.

Each (edge, column) adds 6 entries to a second-difference image that two
running sums turn into coverage, O(K V) per polygon of V vertices on K columns:
how and why in `polygon_differences`; the exact integer units in `coverage`.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp

from avplan_jax.pipeline.raster import raster_windows

# One pixel of coverage in the units of the accumulation image. int32 holds
# 2**31 / COVERAGE_SCALE = 8192 fully overlapping shapes of one channel.
COVERAGE_SCALE = 2**18
# Rows in a block of the running sums (see `_double_running_sum_over_rows`).
_SUM_BLOCK_ROWS = 16


class Rectangles(NamedTuple):
  """Oriented rectangles to draw, in raster coordinates.

  Attributes:
    centre: (..., 2) centres (u, v) [px].
    direction: (..., 2) unit vector of the length axis in raster axes (v down).
    half_extent: (..., 2) half (length, width) [px].
    channel: (...) int32 channel, outside [0, C) (e.g. -1) to draw nothing.
  """

  centre: jnp.ndarray
  direction: jnp.ndarray
  half_extent: jnp.ndarray
  channel: jnp.ndarray


class Polygons(NamedTuple):
  """Simple polygons to draw, in raster coordinates.

  Attributes:
    vertices: (..., V, 2) vertices (u, v) [px], either winding.
    vertex_valid: (..., V) bool prefix (closing back to the first vertex).
    channel: (...) int32 channel, outside [0, C) (e.g. -1) to draw nothing.
  """

  vertices: jnp.ndarray
  vertex_valid: jnp.ndarray
  channel: jnp.ndarray


def one_shape_axis(shapes):
  """`Rectangles` / `Polygons` (...) reshaped to (S,): the same shapes in order.

  XLA's CPU backend vectorises along the last axis, and the map's short
  trailing ones (15 quads of a lane chunk) defeat it: one long shape axis made
  the map's entries about 2x faster (benchmarks/bench_rasterize.py).
  """
  batch_ndim = shapes.channel.ndim
  return type(shapes)(
      *(x.reshape((-1,) + x.shape[batch_ndim:]) for x in shapes)
  )


def window_columns(max_extent_px: float) -> int:
  """Columns K a window needs to hold any polygon at most `max_extent_px` wide.

  A polygon whose u-range has width w meets at most floor(w) + 2 pixel columns.
  """
  return int(max_extent_px) + 2


def rectangle_corners(rectangles: Rectangles):
  """(..., 4, 2) corners of `rectangles`, in order around the rectangle."""
  along = rectangles.direction * rectangles.half_extent[..., :1]
  normal = jnp.stack(
      [-rectangles.direction[..., 1], rectangles.direction[..., 0]], -1
  )
  across = normal * rectangles.half_extent[..., 1:]
  centre = rectangles.centre
  return jnp.stack(
      [
          centre + along + across,
          centre - along + across,
          centre - along - across,
          centre + along - across,
      ],
      -2,
  )


def _first_column(u_min, width):
  """(...) int32 first pixel column of windows whose shapes start at u_min.

  Windows start at the image's left edge at the earliest (the clip also keeps
  far-away shapes' columns within int32).
  """
  return jnp.floor(jnp.clip(u_min + 0.5, 0.0, width + 1.0)).astype(jnp.int32)


def _edge_piece_rows(v_first, v_last, width_units, height):
  """Second-difference entries of the area below one edge piece in a column.

  The piece runs over `width_units` (in 1 / COVERAGE_SCALE px) of the column
  with v (in pixel-row units: row r spans [r, r + 1]) going linearly between
  v_first and v_last. Below it, row r holds T(r) = the area of the piece's
  part of the column in row r that lies below the piece: 0 above, `width_units`
  below, and in between the mean over the piece of clip(r + 1 - v, 0, 1). The
  part of the piece above row 0 counts as a constant below it.

  Args:
    v_first, v_last: (...) float32 v at the piece's two ends.
    width_units: (...) int32 width of the piece >= 0.
    height: static H (rows below H are never read).

  Returns:
    rows: (..., 6) int32 rows of the entries (H or more: drop).
    values: (..., 6) int32 entries: two running sums over the rows give T.
  """
  # A trailing axis for the rows of the entries.
  v_first, v_last = v_first[..., None], v_last[..., None]
  width_units = width_units[..., None]
  lo = jnp.minimum(v_first, v_last)
  hi = jnp.maximum(v_first, v_last)
  span = hi - lo
  safe_span = jnp.where(span > 0, span, 1.0)
  # Split the piece at row 0: the part above adds its width to every row.
  fraction_above = jnp.where(
      hi <= 0, 1.0, jnp.where(lo < 0, -lo / safe_span, 0.0)
  )
  above = jnp.round(width_units * fraction_above).astype(jnp.int32)
  rest = width_units - above
  lo = jnp.maximum(lo, 0.0)
  hi = jnp.maximum(hi, 0.0)
  span = hi - lo
  safe_span = jnp.where(span > 0, span, 1.0)
  limit = height + 1.0  # keeps rows within int32; rows >= H are dropped
  first = jnp.floor(jnp.minimum(lo, limit)).astype(jnp.int32)
  last = jnp.floor(jnp.minimum(hi, limit)).astype(jnp.int32)
  rest_f = rest.astype(jnp.float32)

  half_inverse_span = 1.0 / (2.0 * safe_span)

  def below_mean(d, exact_division):
    """Mean over the piece of max(0, d - (v - lo)), v uniform on [lo, hi]."""
    quadratic = (
        d * d / (2.0 * safe_span)
        if exact_division
        else d * d * half_inverse_span
    )
    return jnp.where(
        d <= 0, 0.0, jnp.where(d >= span, d - 0.5 * span, quadratic)
    )

  def explicit(row, exact_division=False):
    d = row.astype(jnp.float32) - lo
    return jnp.round(
        rest_f
        * (below_mean(d + 1.0, exact_division) - below_mean(d, exact_division))
    ).astype(jnp.int32)

  # Between the piece's first and last rows T is linear in the row, so the
  # explicit form is needed on three rows only (it was evaluated on all 18
  # rows the second differences read). Its division differs on two of them,
  # as in the rasters the tests pin (drawn when XLA turned the division by a
  # broadcast into a product with the reciprocal): a few entries round
  # differently by one unit otherwise.
  ramp_start = explicit(first + 1, exact_division=True)
  ramp_slope = jnp.round(rest_f / safe_span).astype(jnp.int32)
  at_first, at_last = explicit(first), explicit(last)

  def area_below(row):
    inside = jnp.where(
        row == first,
        at_first,
        jnp.where(
            row == last, at_last, ramp_start + ramp_slope * (row - first - 1)
        ),
    )
    rest_part = jnp.where(row < first, 0, jnp.where(row > last, rest, inside))
    return rest_part + jnp.where(row >= 0, above, 0)

  def second_difference(row):
    return area_below(row) - 2 * area_below(row - 1) + area_below(row - 2)

  offsets = jnp.arange(3, dtype=jnp.int32)
  start_rows = first + offsets
  end_rows = last + offsets
  # End entries on rows the start entries already hold are not repeated.
  end_rows = jnp.where(end_rows > first + 2, end_rows, height)
  rows = jnp.concatenate([start_rows, end_rows], -1)
  return rows, second_difference(rows)


class Edges(NamedTuple):
  """Polygon edges prepared for their entries, in pixel-edge coordinates.

  Pixel (row, col) is [col, col + 1] x [row, row + 1] here (raster coordinates
  + 1/2). Each edge runs from `left` to `right` (u growing).

  Attributes:
    left, right: (..., 2) end points, left[..., 0] <= right[..., 0].
    inverse_run: (...) 1 / (right_u - left_u), 1 where that is 0.
    weight: (...) int32 +1 (adds the area below it), -1 (takes it away) or
      0 (draws nothing: padding, a dropped channel, a shape with no area).
    channel: (...) int32 channel of the edge's polygon.
  """

  left: jnp.ndarray
  right: jnp.ndarray
  inverse_run: jnp.ndarray
  weight: jnp.ndarray
  channel: jnp.ndarray


def polygon_edges(vertices, vertex_valid, channel, num_channels: int) -> Edges:
  """`Edges` (..., V) of polygons (..., V vertices) in raster coordinates.

  The area of a polygon inside a pixel is the signed sum over its edges of
  the pixel's area below each edge (see `polygon_differences`); the sign is
  the edge's weight. Invalid vertices and polygons whose channel is outside
  [0, C) get weight 0.
  """
  start = vertices + 0.5
  end = next_vertices(start, vertex_valid)
  cross = start[..., 0] * end[..., 1] - end[..., 0] * start[..., 1]
  double_area = jnp.where(vertex_valid, cross, 0.0).sum(axis=-1)
  # With v pointing down, a positive shoelace sum runs along +u on the upper
  # side: such edges add the area below them, the others take it away.
  forward = end[..., 0] >= start[..., 0]
  weight = jnp.where(
      vertex_valid,
      jnp.sign(double_area)[..., None].astype(jnp.int32)
      * jnp.where(forward, 1, -1),
      0,
  )
  drawn = ((channel >= 0) & (channel < num_channels))[..., None]
  left = jnp.where(forward[..., None], start, end)
  right = jnp.where(forward[..., None], end, start)
  run = right[..., 0] - left[..., 0]
  return Edges(
      left=left,
      right=right,
      inverse_run=1.0 / jnp.where(run > 0, run, 1.0),
      weight=jnp.where(drawn, weight, 0),
      channel=jnp.broadcast_to(channel[..., None], weight.shape),
  )


def column_entries(
    edges: Edges, column, raster_size: tuple[int, int], num_channels: int
):
  """Second-difference entries of each edge's piece in one pixel column.

  Args:
    edges: `Edges` (...).
    column: int32 pixel column, broadcastable to (...).
    raster_size: static (W, H).
    num_channels: static C.

  Returns:
    (indices, values): (..., 6) int32 flat indices into an (H, W, C) array
    (H * W * C to drop) and entries (see `_edge_piece_rows`).
  """
  width, height = raster_size
  size = height * width * num_channels
  left, right = edges.left, edges.right
  column_f = column.astype(jnp.float32)

  def v_at(u):
    t = jnp.clip((u - left[..., 0]) * edges.inverse_run, 0.0, 1.0)
    return left[..., 1] + t * (right[..., 1] - left[..., 1])

  def quantized(u):
    return jnp.round(jnp.clip(u - column_f, 0.0, 1.0) * COVERAGE_SCALE).astype(
        jnp.int32
    )

  # Quantized clip points: a vertex shared by two edges clips to the same
  # integer in both, so a polygon's widths cancel exactly.
  u_first, u_last = quantized(left[..., 0]), quantized(right[..., 0])
  scale = 1.0 / COVERAGE_SCALE
  rows, values = _edge_piece_rows(
      v_at(column_f + u_first * scale),
      v_at(column_f + u_last * scale),
      u_last - u_first,
      height,
  )
  keep = (
      (edges.weight != 0)
      & (u_last > u_first)
      & (column >= 0)
      & (column < width)
  )[..., None] & (rows < height)
  pixel = (column * num_channels + edges.channel)[..., None]
  indices = jnp.where(keep, rows * (width * num_channels) + pixel, size)
  return indices, values * edges.weight[..., None]


def _polygon_entries(
    vertices,
    vertex_valid,
    channel,
    first_column,
    num_columns: int,
    raster_size: tuple[int, int],
    num_channels: int,
    fitted: bool = False,
):
  """Second-difference entries of polygons on their windows of K columns.

  Args:
    vertices: (..., V, 2) raster coordinates.
    vertex_valid: (..., V) bool prefix.
    channel: (...) int32.
    first_column: (...) int32 first column of each window.
    num_columns: static K.
    raster_size: static (W, H).
    num_channels: static C.
    fitted: static; skip the columns right of every drawn polygon
      (`raster_windows`).

  Returns:
    (indices, values): flat int32 indices into an (H, W, C) array (row-major,
    one past its end to drop) and int32 entries, K * prod(...) * V * 6 each.
  """
  width, height = raster_size
  size = height * width * num_channels
  edges = polygon_edges(vertices, vertex_valid, channel, num_channels)

  def entries(k):
    column = (first_column + k)[..., None]  # (..., 1)
    return column_entries(edges, column, raster_size, num_channels)

  needed = None
  if fitted:
    # An edge has entries in a column only where it reaches right of the
    # column's left side: k < (its right end) - first_column.
    right_end = jnp.max(
        jnp.where(vertex_valid, vertices[..., 0] + 0.5, -jnp.inf), -1
    )
    needed = raster_windows.columns_needed(
        right_end - first_column.astype(jnp.float32),
        (edges.weight != 0).any(axis=-1) & (first_column < width),
        num_columns,
    )
  indices, values = raster_windows.scan_window(
      entries, num_columns, needed, (size, 0)
  )
  return indices.reshape(-1), values.reshape(-1)


def next_vertices(vertices, vertex_valid):
  """(..., V, 2) the vertex each edge ends at: the next valid one, else the first."""
  following = jnp.roll(vertices, -1, axis=-2)
  following_valid = jnp.roll(vertex_valid, -1, axis=-1)
  following_valid = following_valid.at[..., -1].set(False)
  return jnp.where(following_valid[..., None], following, vertices[..., :1, :])


def rectangle_differences(
    rectangles: Rectangles,
    num_columns: int,
    raster_size: tuple[int, int],
    num_channels: int,
    fitted: bool = False,
):
  """Second-difference entries of oriented rectangles on windows of K columns.

  Args:
    rectangles: `Rectangles` (...).
    num_columns: K, static; a rectangle meeting more than K columns is cut
      after its K-th column (it never draws outside itself).
    raster_size: static (W, H) of the image; coverage outside it is dropped.
    num_channels: static C.
    fitted: static; skip the window columns right of every drawn shape
      (`raster_windows`: the same coverage, less work when shapes are
      narrower than the window; for unbatched calls, not under `vmap`).

  Returns:
    (indices, values) for `coverage` (see `_polygon_entries`). Cost O(K) per
    rectangle.
  """
  rectangles = one_shape_axis(rectangles)
  corners = rectangle_corners(rectangles)
  return _polygon_entries(
      corners,
      jnp.ones(corners.shape[:-1], bool),
      rectangles.channel,
      _first_column(corners[..., 0].min(axis=-1), raster_size[0]),
      num_columns,
      raster_size,
      num_channels,
      fitted,
  )


def polygon_differences(
    polygons: Polygons,
    num_columns: int,
    raster_size: tuple[int, int],
    num_channels: int,
    fitted: bool = False,
):
  """Second-difference entries of simple polygons on windows of K columns.

  How it works, and why it scales. The area of a polygon inside a pixel is a sum
  over its edges (the signed-area, or "shoelace", decomposition): an edge that
  runs along +u on the polygon's upper side adds the part of the pixel below it
  (larger v), one on the lower side takes it away, so only the edges' own pixels
  need any arithmetic. Within one pixel column, the part below an edge piece is,
  row by row, 0 above the piece, a smooth ramp across it and the piece's width
  below it: a sequence whose second difference is nonzero on at most 6 rows (3
  where the piece starts, 3 where it ends). Each (edge, column) therefore adds 6
  entries to a *second-difference image*, and two running sums down the rows
  turn it into coverage. The cost is O(K V) per polygon of V vertices evaluated
  on K columns, plus two passes over the image, instead of O(H W) per polygon,
  and overlapping shapes need no ordering (their coverage adds).

  Args:
    polygons: `Polygons` (...) of V vertices, either winding, convex or not
      (self-intersecting ones count each part with its winding number). One
      with fewer than 3 valid vertices or no area draws nothing.
    num_columns: K, static; a polygon meeting more than K columns is cut after
      its K-th column (it never draws outside itself).
    raster_size: static (W, H) of the image; coverage outside it is dropped.
    num_channels: static C.
    fitted: static; skip the window columns right of every drawn shape
      (`raster_windows`: the same coverage, less work when shapes are
      narrower than the window; for unbatched calls, not under `vmap`).

  Returns:
    (indices, values) for `coverage` (see `_polygon_entries`). Cost O(K * V)
    per polygon.
  """
  polygons = one_shape_axis(polygons)
  vertices, vertex_valid = polygons.vertices, polygons.vertex_valid
  u_min = jnp.min(jnp.where(vertex_valid, vertices[..., 0], jnp.inf), axis=-1)
  return _polygon_entries(
      vertices,
      vertex_valid,
      polygons.channel,
      _first_column(u_min, raster_size[0]),
      num_columns,
      raster_size,
      num_channels,
      fitted,
  )


def coverage(
    differences: Sequence[jnp.ndarray],
    raster_size: tuple[int, int],
    num_channels: int,
    runs: Sequence[jnp.ndarray] = (),
):
  """Sums second-difference entries (and centre-sampled runs) into coverage.

  The image holds integers in units of 1 / COVERAGE_SCALE of a pixel: the
  entries are rounded so that each edge's contribution below itself is exactly
  its width in those units, and the widths of a polygon's edges cancel exactly,
  so no rounding error survives below a shape (float sums would leave a trail
  down the column). Inside a shape the error is at most a few units (1e-5 px^2)
  plus half a unit per row crossed by a steep edge.

  Args:
    differences: (indices, values) pairs from `rectangle_differences` /
      `polygon_differences`, one per kind of shape.
    raster_size: static (W, H).
    num_channels: static C.
    runs: (starts, stops) pairs of flat indices from
      `raster_centre_runs.rectangle_runs` / `polygon_runs`: rows covered in
      full (COVERAGE_SCALE) from each start to its stop. A run is a step of
      its column's first differences, so it enters the second-difference
      image as that step's difference: +-COVERAGE_SCALE on its row and the
      opposite on the row below.

  Returns:
    (H, W, C) int32 summed coverage of the shapes of each channel, in units of
    1 / COVERAGE_SCALE of a pixel: COVERAGE_SCALE inside a shape, the covered
    fraction of it on its edges, 0 away from every shape.
  """
  image = difference_image(differences, raster_size, num_channels, runs)
  return summed_coverage(image, raster_size, num_channels)


def difference_image(
    differences: Sequence[jnp.ndarray],
    raster_size: tuple[int, int],
    num_channels: int,
    runs: Sequence[jnp.ndarray] = (),
):
  """(H * W * C,) int32 second-difference image of entries and runs.

  The first half of `coverage` (same arguments); more entries can be added
  to it (e.g. `raster_pairs.add_edge_entries`) before `summed_coverage`.
  """
  width, height = raster_size
  row = width * num_channels
  image = jnp.zeros((height * row,), jnp.int32)
  for indices, values in differences:
    image = image.at[indices].add(values, mode="drop")
  for starts, stops in runs:
    # 4 entries, not a start and a stop in a table of first differences read
    # by the one-pass sum: that halves the scatter, but the sum of two inputs
    # no longer fuses into one pass (rasters 1.6-2.2x slower on CPU).
    # Dropped entries point at or past the end, and so do their next rows.
    indices = jnp.concatenate([starts, starts + row, stops, stops + row])
    steps = jnp.repeat(
        jnp.array(
            [COVERAGE_SCALE, -COVERAGE_SCALE, -COVERAGE_SCALE, COVERAGE_SCALE],
            jnp.int32,
        ),
        starts.shape[0],
    )
    image = image.at[indices].add(steps, mode="drop")
  return image


def summed_coverage(image, raster_size: tuple[int, int], num_channels: int):
  """(H * W * C,) int32 second-difference image -> (H, W, C) int32 coverage.

  The second half of `coverage`: two running sums down the rows.
  """
  width, height = raster_size
  # int32 sums wrap around, and the result is exact as long as it fits.
  summed = _double_running_sum_over_rows(
      image.reshape(height, width * num_channels)
  )
  return summed.reshape(height, width, num_channels)


def finished_coverage(
    image,
    raster_size: tuple[int, int],
    num_channels: int,
    finish,
    row_by_row: bool = False,
):
  """`finish(summed_coverage(image, raster_size, num_channels))`.

  Args:
    image: (H * W * C,) int32 second-difference image.
    raster_size: static (W, H).
    num_channels: static C.
    finish: (..., W, C) int32 summed coverage -> (..., W, C') arrays,
      elementwise over the leading dims (e.g. the stored raster values).
    row_by_row: static; take both running sums in a loop over the rows
      (`lax.scan`) that finishes each row as it is summed, so the (H, W, C)
      int32 sums are never written out: the same values, and on CPU, where
      samples are rasterized one at a time, 1.1-1.2x faster rasters
      (benchmarks/bench_rasterize.py). Under `vmap` on an accelerator a
      loop of H steps costs more than the passes: pass False there.

  Returns:
    `finish` of the (H, W, C) summed coverage.
  """
  width, height = raster_size
  if not row_by_row:
    return finish(summed_coverage(image, raster_size, num_channels))
  rows = image.reshape(height, width * num_channels)

  def step(sums, row):
    first, second = sums
    first = first + row
    second = second + first
    return (first, second), finish(second.reshape(width, num_channels))

  # Zeros "like" a row: under `shard_map` they vary per device, as the rows do.
  zero = jax.lax.full_like(rows[0], 0)
  _, finished = jax.lax.scan(step, (zero, zero), rows)
  return finished


def _double_running_sum_over_rows(table):
  """The running sum of the running sum of (H, X) integers along H, one pass.

  XLA's CPU cumsum is several passes over the array. Here each block of
  `_SUM_BLOCK_ROWS` rows takes both sums in an unrolled chain (which fuses
  into one pass), and a block's result is completed with what the rows above
  it contribute: their second sum, plus their first sum once per row of the
  block so far. Integer sums in any order give the same (wrap-around) result.
  """
  height, columns = table.shape
  block = _SUM_BLOCK_ROWS
  padded = -(-height // block) * block
  table = jnp.pad(table, ((0, padded - height), (0, 0)))
  blocks = table.reshape(padded // block, block, columns)
  first = blocks[:, 0]
  second = [first]
  for r in range(1, block):
    first = first + blocks[:, r]
    second.append(second[-1] + first)
  within = jnp.stack(second, axis=1)  # (B, block, X)
  first_total, second_total = first, within[:, -1]  # (B, X), B is small
  first_above = jnp.cumsum(first_total, axis=0) - first_total
  # Rows above block b: their second sum, block by block (each block adds
  # its own plus the first sum above it once per row).
  second_steps = second_total + block * first_above
  second_above = jnp.cumsum(second_steps, axis=0) - second_steps
  rows_so_far = jnp.arange(1, block + 1, dtype=table.dtype)[None, :, None]
  result = within + second_above[:, None] + rows_so_far * first_above[:, None]
  return result.reshape(padded, columns)[:height]
