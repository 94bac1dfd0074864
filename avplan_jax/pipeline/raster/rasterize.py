"""Bird's-eye-view raster of a `Sample`: what the planner sees. Pure, jittable.

Channels (see `channel_names`), each a coverage plane of shape (H, W):

  0 .. K                agents_k: agent boxes k frames ago (K = history_frames)
  K + 1 .. 2K + 1       ego_k: the ego box k frames ago
  with map_layers:
  2K + 2                drivable_area: every valid lane chunk, filled
  2K + 3                lane_boundaries: left and right boundary lines
  2K + 4                crosswalks: filled
  2K + 5 .. 2K + 7      lanes_green, lanes_yellow, lanes_red: lanes by light

Each pixel holds the fraction of its area that the channel's shapes cover, in
[0, 1]; what overlapping shapes do, and the cost: `rasterize`.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from avplan_jax.data import structs
from avplan_jax.pipeline.raster import raster_boxes
from avplan_jax.pipeline.raster import raster_centre_runs
from avplan_jax.pipeline.raster import raster_map
from avplan_jax.pipeline.raster import raster_pairs
from avplan_jax.pipeline.raster import raster_params
from avplan_jax.pipeline.raster import raster_scanline

# The public names of the raster settings live with them; re-exported here.
RasterParams = raster_params.RasterParams
channel_names = raster_params.channel_names
channel_index = raster_params.channel_index
num_channels = raster_params.num_channels
OUTPUT_DTYPES = raster_params.OUTPUT_DTYPES
coverage_fraction = raster_params.coverage_fraction


def _one_sample_at_a_time() -> bool:
  """Whether `rasterize_batch` loops over samples (`lax.map`, on CPU).

  There the running sums go row by row (`raster_scanline.finished_coverage`)
  and `raster_centre_runs` skips window columns right of a sample's widest
  shape (a `lax.cond` runs one branch). Elsewhere samples are vmapped, and a
  vmapped `lax.cond` evaluates both branches.
  """
  return jax.default_backend() == "cpu"


def _box_edges(sample: structs.Sample, params: RasterParams):
  """`Edges` (E,) of the agent and ego boxes of every history frame."""
  boxes = raster_scanline.one_shape_axis(
      raster_boxes.box_rectangles(sample, params)
  )
  corners = raster_scanline.rectangle_corners(boxes)
  return raster_scanline.polygon_edges(
      corners,
      jnp.ones(corners.shape[:-1], bool),
      boxes.channel,
      num_channels(params),
  )


def _map_edges(sample_map: structs.MapPolylines, params: RasterParams):
  """`Edges` (E,) of lane outlines, boundary strokes and crosswalks.

  Exact coverage, drawn on the columns each edge crosses (`raster_pairs`),
  not on windows: no map shape is cut, whatever its size.
  """
  channels = num_channels(params)
  polygons = [
      raster_map.lane_outlines(sample_map, params),
      raster_map.boundary_strokes(sample_map, params),
      raster_map.crosswalk_polygons(sample_map, params),
  ]
  return raster_pairs.concatenated(
      [
          raster_scanline.polygon_edges(
              shapes.vertices, shapes.vertex_valid, shapes.channel, channels
          )
          for shapes in polygons
      ]
  )


def _map_runs(sample_map: structs.MapPolylines, params: RasterParams):
  """Centre-sampled runs of lane quads, boundary lines and crosswalks.

  Exact for shapes at least a pixel wide: none vanishes (see
  `raster_centre_runs`); boundary lines thinner than 1 px could fall between
  the centres, so `RasterParams.from_config` asks for lane_line_width_px >= 1
  unless map_coverage is on.
  """

  def window(extent_m, extra_px=0.0):
    return raster_centre_runs.window_columns(
        extent_m / params.pixel_size + extra_px
    )

  size, channels = params.raster_size, num_channels(params)
  return [
      raster_centre_runs.polygon_runs(
          raster_map.lane_quads(sample_map, params),
          window(params.max_lane_quad_extent_m),
          size,
          channels,
          _one_sample_at_a_time(),
      ),
      raster_centre_runs.rectangle_runs(
          raster_map.boundary_lines(sample_map, params),
          window(params.max_lane_segment_m, params.lane_line_width_px),
          size,
          channels,
          _one_sample_at_a_time(),
      ),
      raster_centre_runs.polygon_runs(
          raster_map.crosswalk_polygons(sample_map, params),
          window(params.max_crosswalk_extent_m),
          size,
          channels,
          _one_sample_at_a_time(),
      ),
  ]


def _merge_lanes_into_drivable_area(covered, params: RasterParams):
  """(..., W, C) summed coverage, the lit lanes also added to `drivable_area`.

  Adding before the clip to 1 makes `drivable_area` exactly what drawing every
  lane into that one channel would give.
  """
  drivable = channel_index(params, "drivable_area")
  every_lane = covered[..., drivable]
  for name in ("lanes_green", "lanes_yellow", "lanes_red"):
    every_lane = every_lane + covered[..., channel_index(params, name)]
  # A select over the channel axis fuses with the float conversion into one
  # pass; a concatenation of channel slices costs XLA's CPU backend ~10x more.
  is_drivable = jnp.arange(covered.shape[-1]) == drivable
  return jnp.where(is_drivable, every_lane[..., None], covered)


def rasterize(sample: structs.Sample, params: RasterParams):
  """BEV raster of one unbatched sample.

  Each pixel holds the fraction of its area that the channel's shapes cover, in
  [0, 1] (see `raster_scanline`; pixel (row, col) is centred on raster
  coordinates (col, row), as in l5kit). Overlapping shapes of one channel add
  their coverage, clipped at 1: exact inside shapes and wherever they do not
  overlap; on a pixel where two edges of overlapping shapes meet it can exceed
  the union's coverage. Only valid entries draw, and anything outside the raster
  leaves no trace. `raster_params.encode_coverage` gives the stored values
  (uint8: round(255 * coverage)).

  Cost, per sample: every edge of a box or (with map_coverage) a map shape
  adds 6 entries per pixel column it crosses (`raster_pairs`; no shape is
  cut, whatever its size), centre-sampled map shapes (without map_coverage)
  add runs on their windows (`raster_centre_runs`), then two running sums
  over the image turn the entries into coverage:

    O(sum over edges of the columns each crosses     boxes, map shapes
      + H W channels)                               the image passes

  On CPU the passes are one loop over the rows that also encodes them
  (`raster_scanline.finished_coverage`); see docs/performance.md for where
  the time goes.

  Args:
    sample: unbatched `Sample` (ego frame), with at least
      `params.history_frames` history frames.
    params: static `RasterParams`.

  Returns:
    (H, W, C) coverage in [0, 1] of `params.output_dtype` (float32 by
    default; uint8 holds round(255 * coverage), see
    `raster_params.encode_coverage`), C = `num_channels(params)`, channel
    order as in the module docstring; row 0 is the top (+y, the ego's left),
    column 0 the left (-x, behind the ego).
  """
  runs = []
  if params.map_layers and not params.map_coverage:
    runs = _map_runs(sample.map, params)
  image = raster_scanline.difference_image(
      [], params.raster_size, num_channels(params), runs
  )
  edges = [_box_edges(sample, params)]
  if params.map_layers and params.map_coverage:
    edges.append(_map_edges(sample.map, params))
  image = raster_pairs.add_edge_entries(
      image,
      raster_pairs.concatenated(edges),
      params.raster_size,
      num_channels(params),
  )

  def finish(covered):
    if params.map_layers:
      covered = _merge_lanes_into_drivable_area(covered, params)
    return raster_params.encode_coverage(
        covered, raster_scanline.COVERAGE_SCALE, params.output_dtype
    )

  return raster_scanline.finished_coverage(
      image,
      params.raster_size,
      num_channels(params),
      finish,
      row_by_row=_one_sample_at_a_time(),
  )


def rasterize_batch(
    samples: structs.Sample,
    params: RasterParams,
    mesh: jax.sharding.Mesh | None = None,
):
  """`rasterize` over any leading batch dims: Sample (...) -> (..., H, W, C).

  On accelerators the batch is vmapped. On CPU it is a loop over samples
  (`lax.map`): a vmapped batch needs a fresh batch-sized difference image
  every call, and the kernel's zeroing of those pages costs more than the
  drawing itself (the loop is 1.2-2.5x faster at batch 64, see
  benchmarks/bench_rasterize.py).

  Args:
    samples: `Sample` batch.
    params: static `RasterParams`.
    mesh: the device mesh the batch's first dim is split over, if any. On a
      CPU mesh of several devices each device loops over its own part of the
      batch (`shard_map`): in one global jit the loop over a split batch runs
      on one device at a time (2 host devices rasterized a batch of 16 1.9x
      faster so, with the same rasters). The first batch dim must divide
      evenly over the mesh.
  """
  batch_shape = samples.ego_pose.shape[:-1]
  flat = jax.tree_util.tree_map(
      lambda x: x.reshape((-1,) + x.shape[len(batch_shape) :]), samples
  )
  one = functools.partial(rasterize, params=params)
  if not _one_sample_at_a_time():
    rasters = jax.vmap(one)(flat)
  elif mesh is None or mesh.size == 1 or len(batch_shape) != 1:
    rasters = jax.lax.map(one, flat)
  else:
    split = jax.sharding.PartitionSpec(mesh.axis_names)
    rasters = jax.shard_map(
        lambda part: jax.lax.map(one, part),
        mesh=mesh,
        in_specs=split,
        out_specs=split,
    )(flat)
  return rasters.reshape(batch_shape + rasters.shape[1:])
