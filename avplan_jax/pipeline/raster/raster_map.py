"""Map elements of a `Sample` as raster polygons: lanes, lines, crosswalks.

Two forms, one per way of drawing the map (`RasterParams.map_coverage`):

- Exact coverage (`lane_outlines`, `boundary_strokes`): a lane chunk of P
  points is one polygon (left boundary forward, right one back) in the channel
  of its light state; each boundary is one stroke polygon, its points offset by
  half the line width to either side (mitred joins), so the line's coverage is
  even along it and through its bends. Each has 2P edges, where the chunk's
  quads and segment rectangles have 4 (P - 1) (the cost is per edge and pixel
  column, see `raster_pairs`).
- Centre sampling (`lane_quads`, `boundary_lines`): the chunk's P - 1 quads
  (left_i, left_i+1, right_i+1, right_i) and a thin rectangle along each
  boundary segment, exactly as long as it (at a bend of angle a consecutive
  rectangles overlap inside and leave a gap outside, each of about
  width^2 * a / 8). Small shapes keep `raster_centre_runs`' windows narrow.

Either way the drivable area is the union of all lanes (see `rasterize`).
"""

from __future__ import annotations

import jax.numpy as jnp

from avplan_jax.data import structs
from avplan_jax.pipeline.raster import raster_params as rp
from avplan_jax.pipeline.raster import raster_scanline


def lane_state_channel(lane_state, params: rp.RasterParams):
  """(...) int32 `LaneLightState` -> (...) int32 channel of the lane's quads.

  Green, yellow and red lanes go to their light channel; the others (NO_LIGHT,
  UNKNOWN) to the `drivable_area` slot, which ends up holding every lane.
  """
  drivable = rp.channel_index(params, "drivable_area")
  channel = jnp.full(lane_state.shape, drivable, jnp.int32)
  for state, name in (
      (structs.LaneLightState.GREEN, "lanes_green"),
      (structs.LaneLightState.YELLOW, "lanes_yellow"),
      (structs.LaneLightState.RED, "lanes_red"),
  ):
    channel = jnp.where(
        lane_state == int(state), rp.channel_index(params, name), channel
    )
  return channel


def lane_quads(
    lane_map: structs.MapPolylines, params: rp.RasterParams
) -> raster_scanline.Polygons:
  """Quads between consecutive boundary points of unbatched lane chunks.

  Args:
    lane_map: unbatched `MapPolylines` (M chunks of P points), ego frame.
    params: raster settings.

  Returns:
    `raster_scanline.Polygons` of shape (M, P - 1) with 4 vertices each; the
    channel is the lane's (see `lane_state_channel`), -1 unless both boundary
    points are valid.
  """
  left = rp.ego_to_pixel(lane_map.lane_left, params)
  right = rp.ego_to_pixel(lane_map.lane_right, params)
  vertices = jnp.stack(
      [left[:, :-1], left[:, 1:], right[:, 1:], right[:, :-1]], axis=-2
  )
  valid = lane_map.lane_valid[:, :-1] & lane_map.lane_valid[:, 1:]
  channel = lane_state_channel(lane_map.lane_state, params)[:, None]
  return raster_scanline.Polygons(
      vertices=vertices,
      vertex_valid=jnp.broadcast_to(valid[..., None], valid.shape + (4,)),
      channel=jnp.where(valid, channel, -1),
  )


def segment_rectangles(
    start, end, width_px, channel
) -> raster_scanline.Rectangles:
  """Rectangles of width `width_px` around segments, as long as the segments.

  Args:
    start, end: (..., 2) segment end points in pixel coordinates.
    width_px: static line width [px].
    channel: (...) int32 channel per segment (-1 to skip).

  Returns:
    `raster_scanline.Rectangles` (...); a zero-length segment has no area.
  """
  delta = end - start
  length = jnp.linalg.norm(delta, axis=-1)
  direction = jnp.where(
      length[..., None] > 0,
      delta / jnp.where(length > 0, length, 1.0)[..., None],
      jnp.array([1.0, 0.0]),
  )
  half_extent = jnp.stack(
      [0.5 * length, jnp.full_like(length, 0.5 * width_px)], -1
  )
  return raster_scanline.Rectangles(
      centre=0.5 * (start + end),
      direction=direction,
      half_extent=half_extent,
      channel=channel,
  )


def boundary_lines(
    lane_map: structs.MapPolylines, params: rp.RasterParams
) -> raster_scanline.Rectangles:
  """Line rectangles along the left and right boundaries of unbatched chunks.

  Returns:
    `raster_scanline.Rectangles` (2, M, P - 1) (left, right boundaries) in the
    `lane_boundaries` channel, -1 unless both end points are valid.
  """
  sides = rp.ego_to_pixel(
      jnp.stack([lane_map.lane_left, lane_map.lane_right]), params
  )
  valid = lane_map.lane_valid[:, :-1] & lane_map.lane_valid[:, 1:]
  channel = jnp.where(valid, rp.channel_index(params, "lane_boundaries"), -1)
  return segment_rectangles(
      sides[:, :, :-1],
      sides[:, :, 1:],
      params.lane_line_width_px,
      jnp.broadcast_to(channel, (2,) + channel.shape),
  )


def crosswalk_polygons(
    lane_map: structs.MapPolylines, params: rp.RasterParams
) -> raster_scanline.Polygons:
  """Crosswalk polygons of an unbatched map: `Polygons` (C,) of Q vertices."""
  channel = jnp.where(
      lane_map.crosswalk_exists, rp.channel_index(params, "crosswalks"), -1
  )
  return raster_scanline.Polygons(
      vertices=rp.ego_to_pixel(lane_map.crosswalk, params),
      vertex_valid=lane_map.crosswalk_valid,
      channel=channel.astype(jnp.int32),
  )


# Mitres of boundary strokes are at most this many half widths long: sharper
# joins than ~120 degrees are cut back (lane boundaries bend far less).
_MITRE_LIMIT = 2.0


def _outline(forward, backward, valid):
  """Polygons (...) of 2P vertices: `forward` points in order, then `backward`.

  Args:
    forward, backward: (..., P, 2) the two sides of a strip.
    valid: (..., P) bool prefix of valid points.

  Returns:
    (vertices (..., 2P, 2), vertex_valid (..., 2P) prefix): the first n
    forward points, then the first n backward points in reverse (n valid
    points); no vertex is valid where n < 2.
  """
  points = valid.shape[-1]
  count = jnp.sum(valid, axis=-1, keepdims=True)  # (..., 1)
  slot = jnp.arange(2 * points, dtype=jnp.int32)
  index = jnp.where(slot < count, slot, points + 2 * count - 1 - slot)
  index = jnp.clip(index, 0, 2 * points - 1)
  both = jnp.concatenate([forward, backward], axis=-2)
  vertices = jnp.take_along_axis(both, index[..., None], axis=-2)
  vertex_valid = (slot < 2 * count) & (count >= 2)
  return vertices, vertex_valid


def lane_outlines(
    lane_map: structs.MapPolylines, params: rp.RasterParams
) -> raster_scanline.Polygons:
  """One polygon per unbatched lane chunk: left boundary, then right reversed.

  Returns:
    `raster_scanline.Polygons` (M,) of 2P vertices in the lane's channel (see
    `lane_state_channel`), -1 for chunks of fewer than 2 valid points. Its
    coverage is that of the chunk's `lane_quads` where those all wind the
    same way (their shared edges cancel).
  """
  vertices, vertex_valid = _outline(
      rp.ego_to_pixel(lane_map.lane_left, params),
      rp.ego_to_pixel(lane_map.lane_right, params),
      lane_map.lane_valid,
  )
  channel = lane_state_channel(lane_map.lane_state, params)
  return raster_scanline.Polygons(
      vertices=vertices,
      vertex_valid=vertex_valid,
      channel=jnp.where(vertex_valid[:, 0], channel, -1),
  )


def _mitre_offsets(points, valid, half_width):
  """(..., P, 2) offsets of a polyline's points to one side of its stroke.

  Each point moves along the mean normal of its two segments, by half_width
  / cos(half the turn) (a mitred join; the ends and points next to a
  zero-length segment take their one segment's normal), so the offset sides
  stay half_width from the segments.
  """
  segment = points[..., 1:, :] - points[..., :-1, :]
  length = jnp.linalg.norm(segment, axis=-1, keepdims=True)
  has_length = (length > 0) & (valid[..., 1:, None] & valid[..., :-1, None])
  normal = jnp.where(
      has_length,
      jnp.stack([-segment[..., 1], segment[..., 0]], -1)
      / jnp.where(has_length, length, 1.0),
      0.0,
  )
  pad = jnp.zeros_like(normal[..., :1, :])
  before = jnp.concatenate([pad, normal], axis=-2)  # segment ending here
  after = jnp.concatenate([normal, pad], axis=-2)  # segment starting here
  before_missing = jnp.all(before == 0, axis=-1, keepdims=True)
  after_missing = jnp.all(after == 0, axis=-1, keepdims=True)
  before = jnp.where(before_missing, after, before)
  after = jnp.where(after_missing, before, after)
  cosine_sum = 1.0 + jnp.sum(before * after, axis=-1, keepdims=True)
  # |before + after| / (1 + cos) = 1 / cos(turn / 2) half widths; at most
  # _MITRE_LIMIT of them.
  floor = 2.0 / (_MITRE_LIMIT * _MITRE_LIMIT)
  return (before + after) * (half_width / jnp.maximum(cosine_sum, floor))


def boundary_strokes(
    lane_map: structs.MapPolylines, params: rp.RasterParams
) -> raster_scanline.Polygons:
  """Stroke polygons of the left and right boundaries of unbatched chunks.

  Returns:
    `raster_scanline.Polygons` (2, M) (left, right boundaries) of 2P
    vertices, `lane_line_width_px` wide around each boundary, as long as it
    (flat ends), in the `lane_boundaries` channel; -1 for chunks of fewer
    than 2 valid points.
  """
  sides = rp.ego_to_pixel(
      jnp.stack([lane_map.lane_left, lane_map.lane_right]), params
  )
  valid = jnp.broadcast_to(lane_map.lane_valid, sides.shape[:-1])
  offset = _mitre_offsets(sides, valid, 0.5 * params.lane_line_width_px)
  vertices, vertex_valid = _outline(sides + offset, sides - offset, valid)
  channel = rp.channel_index(params, "lane_boundaries")
  return raster_scanline.Polygons(
      vertices=vertices,
      vertex_valid=vertex_valid,
      channel=jnp.where(vertex_valid[..., 0], channel, -1),
  )
