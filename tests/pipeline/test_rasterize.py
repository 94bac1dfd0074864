"""Exact-value tests of the BEV rasterizer.

Expected values are derived by hand from the l5kit convention: an ego-frame
point (x, y) is at raster coordinates (u, v) = (cx W + x / s, (1 - cy) H -
y / s), pixel (row, col) is the square [col - 1/2, col + 1/2] x [row - 1/2,
row + 1/2] centred on (u, v) = (col, row), and it holds the fraction of its
area inside the shapes. With the defaults (224 x 224, s = 0.5 m, (0.25, 0.5))
the ego is at (u, v) = (56, 112), the middle of pixel (row 112, col 56).
Coverage is exact up to the rasterizer's fixed point (1 / 2**18 px^2 per
entry): `EXACT` is the tolerance of values derived by hand.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from avplan_jax.data import samples as samples_lib
from avplan_jax.data import structs
from avplan_jax.pipeline.raster import raster_boxes
from avplan_jax.pipeline.raster import raster_centre_runs
from avplan_jax.pipeline.raster import raster_map
from avplan_jax.pipeline.raster import raster_pairs
from avplan_jax.pipeline.raster import raster_params
from avplan_jax.pipeline.raster import raster_scanline
from avplan_jax.pipeline.raster import rasterize
from avplan_jax.testing import scene_factory
from configs import base

HISTORY = 2
BOXES = rasterize.RasterParams(history_frames=HISTORY, map_layers=False)
_rasterize = jax.jit(rasterize.rasterize, static_argnames="params")
# Coverage values derived by hand agree to this (float32 geometry and the
# rasterizer's 2**-18 fixed point stay well below it).
EXACT = 1e-4


def box_sample(
    agent_xy, agent_yaw, agent_extent, agent_valid, ego_valid=True
) -> structs.Sample:
  """Unbatched sample of N agents over HISTORY + 1 frames and an empty map.

  Args:
    agent_xy: (N, H + 1, 2); agent_yaw: (N, H + 1); agent_extent: (N, 2);
    agent_valid: (N, H + 1).
    ego_valid: the ego box (at the origin, heading +x) is drawn in every frame.
  """
  agent_xy = np.asarray(agent_xy, np.float32)
  n, frames = agent_xy.shape[:2]
  zeros = functools.partial(np.zeros, dtype=np.float32)
  return structs.Sample(
      scene_index=np.int32(0),
      frame_index=np.int32(0),
      ego_pose=zeros(3),
      ego_extent=np.float32([structs.EGO_LENGTH_M, structs.EGO_WIDTH_M]),
      ego_history_xy=zeros((frames, 2)),
      ego_history_yaw=zeros(frames),
      ego_history_valid=np.full(frames, ego_valid),
      ego_future_xy=zeros((3, 2)),
      ego_future_yaw=zeros(3),
      ego_future_valid=np.ones(3, bool),
      agent_xy=agent_xy,
      agent_yaw=np.asarray(agent_yaw, np.float32),
      agent_extent=np.asarray(agent_extent, np.float32),
      agent_velocity=zeros((n, 2)),
      agent_label=np.full(n, structs.L5_LABEL_INDEX["CAR"], np.int32),
      agent_track_id=np.arange(n, dtype=np.int32),
      agent_valid=np.asarray(agent_valid, bool),
      agent_future_xy=zeros((n, 3, 2)),
      agent_future_yaw=zeros((n, 3)),
      agent_future_valid=np.zeros((n, 3), bool),
      map=scene_factory.empty_map(
          num_lanes=2, lane_points=4, num_crosswalks=1, crosswalk_points=4
      ),
  )


def still_agents(xy, yaw, extent, valid=None, ego_valid=True):
  """Agents standing at xy (N, 2) with yaw (N,), valid in every frame."""
  xy = np.asarray(xy, np.float32)
  frames = HISTORY + 1
  valid = np.ones((len(xy), frames), bool) if valid is None else valid
  return box_sample(
      np.repeat(xy[:, None], frames, 1),
      np.repeat(np.asarray(yaw, np.float32)[:, None], frames, 1),
      extent,
      valid,
      ego_valid,
  )


def channel(image, params, name):
  return np.asarray(image[..., rasterize.channel_index(params, name)])


def pixels(mask):
  """Set of (row, col) of the nonzero entries of a (H, W) array."""
  return set(zip(*np.nonzero(mask)))


def outer(rows, row_values, cols, col_values, size=(224, 224)):
  """(H, W) zeros with row_values x col_values on rows x cols (separable)."""
  image = np.zeros((size[1], size[0]))
  image[np.ix_(rows, cols)] = np.outer(row_values, col_values)
  return image


def _clip(polygon, axis, bound, keep_below):
  """Sutherland-Hodgman: the part of `polygon` on one side of a grid line."""
  kept = []
  for p, q in zip(polygon, polygon[1:] + polygon[:1]):
    p_in = p[axis] <= bound if keep_below else p[axis] >= bound
    q_in = q[axis] <= bound if keep_below else q[axis] >= bound
    if p_in:
      kept.append(p)
    if p_in != q_in:
      kept.append(p + (bound - p[axis]) / (q[axis] - p[axis]) * (q - p))
  return kept


def exact_coverage(vertices, raster_size):
  """(H, W) area of each pixel inside a convex polygon (raster coords, float64).

  Clips the polygon to every pixel square it may meet: the definition of
  coverage, computed independently of the rasterizer.
  """
  width, height = raster_size
  vertices = np.asarray(vertices, np.float64)
  image = np.zeros((height, width))
  low = np.floor(vertices.min(axis=0) + 0.5).astype(int)
  high = np.floor(vertices.max(axis=0) + 0.5).astype(int)
  for row in range(max(low[1], 0), min(high[1], height - 1) + 1):
    for col in range(max(low[0], 0), min(high[0], width - 1) + 1):
      part = list(vertices)
      for axis, bound, keep_below in (
          (0, col - 0.5, False),
          (0, col + 0.5, True),
          (1, row - 0.5, False),
          (1, row + 0.5, True),
      ):
        part = _clip(part, axis, bound, keep_below) if part else part
      if len(part) >= 3:
        p = np.array(part)
        q = np.roll(p, -1, axis=0)
        image[row, col] = 0.5 * abs(
            np.sum(p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1])
        )
  return image


def box_corners(centre_xy, yaw, extent, params):
  """(4, 2) raster coordinates of the corners of an ego-frame box."""
  c, s = np.cos(yaw), np.sin(yaw)
  half = np.asarray(extent, np.float64) / 2
  local = np.array([(1, 1), (-1, 1), (-1, -1), (1, -1)]) * half
  xy = np.asarray(centre_xy) + local @ np.array([[c, s], [-s, c]])
  width, height = params.raster_size
  cx, cy = params.ego_center
  return np.stack(
      [
          cx * width + xy[:, 0] / params.pixel_size,
          (1 - cy) * height - xy[:, 1] / params.pixel_size,
      ],
      -1,
  )


def exact_box(centre_xy, yaw, extent, params):
  """(H, W) exact coverage of an ego-frame box (see `exact_coverage`)."""
  return exact_coverage(
      box_corners(centre_xy, yaw, extent, params), params.raster_size
  )


# ------------------------------------------------------------ params, channels


def test_channel_names_order_and_count():
  with_map = rasterize.RasterParams(history_frames=2, map_layers=True)
  assert rasterize.channel_names(with_map) == (
      "agents_0",
      "agents_1",
      "agents_2",
      "ego_0",
      "ego_1",
      "ego_2",
      "drivable_area",
      "lane_boundaries",
      "crosswalks",
      "lanes_green",
      "lanes_yellow",
      "lanes_red",
  )
  assert rasterize.num_channels(with_map) == 12
  assert rasterize.num_channels(BOXES) == 6
  assert rasterize.channel_index(with_map, "lanes_red") == 11
  with pytest.raises(ValueError, match="'crosswalks' is not drawn"):
    rasterize.channel_index(BOXES, "crosswalks")


def test_params_from_base_config_are_the_defaults_and_hashable():
  params = rasterize.RasterParams.from_config(base.get_config().raster)
  assert params == rasterize.RasterParams()
  assert hash(params) == hash(rasterize.RasterParams())


@pytest.mark.parametrize(
    "field, value, message",
    [
        (
            "pixel_size",
            0.0,
            "config.raster.pixel_size must be a positive number",
        ),
        (
            "history_frames",
            -1,
            "config.raster.history_frames must be an integer",
        ),
        ("size", (224, 0), "config.raster.size must be positive"),
        ("ego_center", (0.25,), "config.raster.ego_center must hold 2 values"),
        (
            "lane_line_width_px",
            0.5,
            "config.raster.lane_line_width_px must be >= 1 with "
            "config.raster.map_coverage=False",
        ),
    ],
)
def test_params_from_config_name_the_bad_field(field, value, message):
  config = base.get_config().raster
  with config.unlocked():
    config[field] = value
  with pytest.raises(ValueError, match=message):
    rasterize.RasterParams.from_config(config)


def test_unknown_output_dtype_names_the_field():
  config = base.get_config().raster
  with config.unlocked():
    config.dtype = "float16"
  with pytest.raises(ValueError, match="config.raster.dtype must be one of"):
    rasterize.RasterParams.from_config(config)


def test_ego_to_pixel_follows_l5kit():
  params = rasterize.RasterParams()
  got = raster_params.ego_to_pixel(
      jnp.array([[0.0, 0.0], [10.0, -3.0]]), params
  )
  np.testing.assert_allclose(got, [[56.0, 112.0], [76.0, 118.0]])


# ------------------------------------------------------------------ boxes


def test_pixel_centres_are_at_integer_raster_coordinates():
  # A 1.5 x 0.5 m box at x = 10 m spans u in [74.5, 77.5], v in [111.5,
  # 112.5]: exactly pixels (112, 75..77), as l5kit (cv2) places pixels. With
  # centres at half-integers it would straddle rows 111/112 and columns 74..77.
  sample = still_agents([(10.0, 0.0)], [0.0], [(1.5, 0.5)], ego_valid=False)
  agents = channel(_rasterize(sample, params=BOXES), BOXES, "agents_0")
  np.testing.assert_allclose(
      agents, outer([112], [1.0], [75, 76, 77], [1.0, 1.0, 1.0]), atol=EXACT
  )


def test_agent_at_10m_ahead_and_ego_land_where_l5kit_puts_them():
  sample = still_agents([(10.0, 0.0)], [0.0], [(4.3, 1.7)])
  image = _rasterize(sample, params=BOXES)
  # x in 10 +- 2.15 -> u in 76 +- 4.3 = [71.7, 80.3]: columns 72 and 80 are
  # 0.8 covered, 73..79 fully; y in +-0.85 -> v in 112 -+ 1.7 = [110.3,
  # 113.7]: rows 110 and 114 are 0.2 covered, 111..113 fully.
  expected = outer(
      range(110, 115),
      [0.2, 1, 1, 1, 0.2],
      range(72, 81),
      [0.8] + [1] * 7 + [0.8],
  )
  np.testing.assert_allclose(
      channel(image, BOXES, "agents_0"), expected, atol=EXACT
  )
  # Ego 4.87 x 1.85 m at the origin: u in 56 +- 4.87, v in 112 +- 1.85, in
  # the middle of pixel (112, 56): a footprint symmetric about that pixel.
  ego = outer(
      range(110, 115),
      [0.35, 1, 1, 1, 0.35],
      range(51, 62),
      [0.37] + [1] * 9 + [0.37],
  )
  drawn_ego = channel(image, BOXES, "ego_0")
  np.testing.assert_allclose(drawn_ego, ego, atol=EXACT)
  window = drawn_ego[112 - 4 : 112 + 5, 56 - 6 : 56 + 7]
  np.testing.assert_allclose(window, window[::-1, ::-1], atol=EXACT)
  assert image.dtype == jnp.float32


@pytest.mark.parametrize("yaw", [0.0, 0.4, -2.3])
def test_box_coverage_is_the_area_of_each_pixel_inside_it(yaw):
  extent = np.array([4.6, 1.9])
  centre = np.array([12.1, -3.3])
  sample = still_agents([centre], [yaw], [extent])
  drawn = channel(_rasterize(sample, params=BOXES), BOXES, "agents_0")
  np.testing.assert_allclose(
      drawn, exact_box(centre, yaw, extent, BOXES), atol=EXACT
  )
  np.testing.assert_allclose(
      drawn.sum(), extent.prod() / BOXES.pixel_size**2, rtol=1e-5
  )


@pytest.mark.parametrize("pixel_size", [0.5, 1.0])
def test_every_small_box_shows_with_its_area(pixel_size):
  # 64 boxes from 0.3 x 0.3 m to 1 x 1 m at random sub-pixel positions and
  # headings, 4 m or more apart: each lights the pixel
  # holding its centre, and its coverage adds up to its area (exactly, far
  # tighter than the perimeter tolerance of a centre-sampled raster).
  rng = np.random.default_rng(7)
  params = BOXES._replace(pixel_size=pixel_size)
  grid = np.stack(np.meshgrid(np.arange(8), np.arange(8)), -1).reshape(-1, 2)
  centre = grid * 5.0 + [4.0, -20.0] + rng.uniform(-0.5, 0.5, (64, 2))
  extent = rng.uniform(0.3, 1.0, (64, 2))
  extent[0] = (0.3, 0.3)
  yaw = rng.uniform(-np.pi, np.pi, 64)
  sample = still_agents(centre, yaw, extent, ego_valid=False)
  drawn = channel(_rasterize(sample, params=params), params, "agents_0")
  u, v = np.asarray(
      raster_params.ego_to_pixel(jnp.asarray(centre, jnp.float32), params)
  ).T
  centre_pixels = drawn[
      np.floor(v + 0.5).astype(int), np.floor(u + 0.5).astype(int)
  ]
  assert (centre_pixels > 0).all()
  # Each box's neighbourhood (2 m around its centre) holds its area.
  half = int(np.ceil(2.0 / pixel_size))
  for (col, row), area in zip(
      np.floor(np.stack([u, v], -1) + 0.5).astype(int),
      extent.prod(axis=-1) / pixel_size**2,
  ):
    near = drawn[row - half : row + half + 1, col - half : col + half + 1]
    np.testing.assert_allclose(near.sum(), area, atol=1e-3)
  np.testing.assert_allclose(
      drawn.sum(), extent.prod(axis=-1).sum() / pixel_size**2, rtol=1e-4
  )


def test_translation_by_whole_pixels_shifts_the_image_exactly():
  # Binary-exact positions: 3 px to the right (+x) and 2 px down (-y).
  before = still_agents([(10.25, 2.125)], [0.3], [(4.6, 1.9)])
  after = still_agents([(10.25 + 1.5, 2.125 - 1.0)], [0.3], [(4.6, 1.9)])
  moved = channel(_rasterize(after, params=BOXES), BOXES, "agents_0")
  original = channel(_rasterize(before, params=BOXES), BOXES, "agents_0")
  assert original.sum() > 0
  np.testing.assert_array_equal(moved, np.roll(original, (2, 3), axis=(0, 1)))


def test_quarter_turn_transposes_the_footprint():
  # Centred on pixel (112, 76): the footprint is symmetric about that pixel
  # and a quarter turn swaps its rows and columns around it.
  def footprint(yaw):
    sample = still_agents([(10.0, 0.0)], [yaw], [(3.3, 1.7)])
    image = channel(_rasterize(sample, params=BOXES), BOXES, "agents_0")
    return image[112 - 8 : 112 + 9, 76 - 8 : 76 + 9]

  lengthwise, turned = footprint(0.0), footprint(np.pi / 2)
  # 3.3 x 1.7 m = 6.6 x 3.4 px around the pixel centre: columns 73..79 (0.8
  # at both ends), rows 110..114 (0.2 at both ends).
  np.testing.assert_allclose(
      lengthwise,
      outer(
          range(6, 11),
          [0.2, 1, 1, 1, 0.2],
          range(5, 12),
          [0.8] + [1] * 5 + [0.8],
          (17, 17),
      ),
      atol=EXACT,
  )
  np.testing.assert_allclose(turned, lengthwise.T, atol=EXACT)


def test_history_frames_go_to_their_channels_and_invalid_frames_to_none():
  frames = HISTORY + 1
  xy = np.stack([[10.0 - 2.0 * k, 5.0] for k in range(frames)])[None]
  valid = np.array([[True, False, True]])
  sample = box_sample(xy, np.zeros((1, frames)), [(4.3, 1.7)], valid)
  image = _rasterize(sample, params=BOXES)
  now = still_agents([(10.0, 5.0)], [0.0], [(4.3, 1.7)])
  two_ago = still_agents([(6.0, 5.0)], [0.0], [(4.3, 1.7)])
  np.testing.assert_array_equal(
      channel(image, BOXES, "agents_0"),
      channel(_rasterize(now, params=BOXES), BOXES, "agents_0"),
  )
  assert channel(image, BOXES, "agents_1").sum() == 0
  np.testing.assert_array_equal(
      channel(image, BOXES, "agents_2"),
      channel(_rasterize(two_ago, params=BOXES), BOXES, "agents_0"),
  )


def test_outside_and_masked_agents_leave_no_trace():
  base_sample = still_agents([(10.0, 0.0)], [0.0], [(4.3, 1.7)])
  valid = np.ones((3, HISTORY + 1), bool)
  valid[2] = False  # masked: a real-looking box that must not draw
  crowded = still_agents(
      [(10.0, 0.0), (500.0, 3.0), (20.0, 5.0)],
      [0.0, 0.0, 0.7],
      [(4.3, 1.7), (4.3, 1.7), (4.5, 2.0)],
      valid,
  )
  np.testing.assert_array_equal(
      np.asarray(_rasterize(crowded, params=BOXES)),
      np.asarray(_rasterize(base_sample, params=BOXES)),
  )


def test_overlapping_boxes_add_their_coverage_up_to_one():
  pair = still_agents(
      [(10.0, 0.0), (11.5, 0.5)], [0.0, 0.6], [(4.3, 1.7), (4.3, 1.7)]
  )
  one = still_agents([(10.0, 0.0)], [0.0], [(4.3, 1.7)])
  other = still_agents([(11.5, 0.5)], [0.6], [(4.3, 1.7)])

  def agents(sample):
    return channel(_rasterize(sample, params=BOXES), BOXES, "agents_0")

  both, first, second = agents(pair), agents(one), agents(other)
  np.testing.assert_allclose(both, np.minimum(first + second, 1.0), atol=EXACT)
  assert both.max() == 1.0 and (first + second).max() > 1.5
  np.testing.assert_array_equal(both > 0, (first > 0) | (second > 0))


def test_boxes_of_any_size_are_drawn_in_full():
  # A 30 m articulated bus, an 18 m bus and cars, none cut.
  agents = [
      ((5.0, -20.0), 0.5, np.array([18.0, 2.5])),
      ((20.0, -35.0), -0.3, np.array([30.0, 3.0])),
  ] + [((30.0, 10.0), 0.0, np.array([4.3, 1.7]))] * 3
  sample = still_agents(
      [a[0] for a in agents], [a[1] for a in agents], [a[2] for a in agents]
  )
  exact = sum(exact_box(*agent, BOXES) for agent in agents[:2])
  below_ego = np.arange(224)[:, None] > 112  # the cars are at y > 0
  drawn = channel(_rasterize(sample, params=BOXES), BOXES, "agents_0")
  np.testing.assert_allclose(drawn * below_ego, exact, atol=EXACT)


def test_boxes_across_the_left_edge_draw_their_visible_part():
  # An 18 m bus centred 30 m behind the ego spans u in [-22, 14] and v in
  # 91.8 +- 2.5: its visible part (columns 0..14, the last half covered).
  extent = np.array([18.0, 2.5])
  sample = still_agents([(-30.0, 10.1)], [0.0], [extent], ego_valid=False)
  drawn = channel(_rasterize(sample, params=BOXES), BOXES, "agents_0")
  expected = outer(
      range(89, 95), [0.2, 1, 1, 1, 1, 0.8], range(0, 15), [1] * 14 + [0.5]
  )
  np.testing.assert_allclose(drawn, expected, atol=EXACT)


def test_too_short_a_history_names_the_config_fields():
  sample = still_agents([(10.0, 0.0)], [0.0], [(4.3, 1.7)])
  with pytest.raises(ValueError, match="config.raster.history_frames=5"):
    rasterize.rasterize(sample, BOXES._replace(history_frames=5))


# ------------------------------------------------------------------- map

ROAD = rasterize.RasterParams(
    max_lane_quad_extent_m=12.0, max_lane_segment_m=11.0
)
ROAD_COVERAGE = ROAD._replace(map_coverage=True)
ROAD_SHAPE = samples_lib.SampleShape(
    history_frames=0,
    future_frames=12,
    max_agents=4,
    max_lanes=4,
    max_crosswalks=2,
)


def road_sample(lane_state=structs.LaneLightState.GREEN):
  """Frame 5 of the straight road: the ego at scene x = 5, so the lane spans
  ego x in [-5, 145] (u in [46, 346]) and y in [-1.75, 1.75] (v in [108.5,
  115.5]: rows 109..115, its edges on the pixel borders); the crosswalk spans
  x in [55, 59], y in [-4, 4] (u in [166, 174], v in [104, 120])."""
  scene = scene_factory.straight_road_scene()
  scene = scene.replace(
      lane_state=np.where(
          np.arange(4) == 0, np.int32(lane_state), scene.lane_state
      )
  )
  batch = samples_lib.samples_at_frames(scene, jnp.array([5]), ROAD_SHAPE)
  return jax.tree_util.tree_map(lambda x: x[0], batch)


# The lane with coverage: rows 109..115, column 46 half covered (u from 46),
# then in full.
LANE_COVERAGE = outer(
    range(109, 116), [1] * 7, range(46, 224), [0.5] + [1] * 177
)
# Centre-sampled: the same rows, and column 46 in full (its centre is on the
# lane's edge, and edges are closed).
LANE = outer(range(109, 116), [1] * 7, range(46, 224), [1] * 178)


def test_lane_and_crosswalk_have_exact_coverage_with_map_coverage():
  image = _rasterize(road_sample(), params=ROAD_COVERAGE)
  np.testing.assert_allclose(
      channel(image, ROAD, "drivable_area"), LANE_COVERAGE, atol=EXACT
  )
  np.testing.assert_allclose(
      channel(image, ROAD, "lanes_green"), LANE_COVERAGE, atol=EXACT
  )
  # 1 px lines centred on v = 108.5 and 115.5 cover half of rows 108, 109 and
  # 115, 116, evenly along the lane (its segments abut), from u = 46.
  lines = outer(
      [108, 109, 115, 116], [0.5] * 4, range(46, 224), [0.5] + [1] * 177
  )
  np.testing.assert_allclose(
      channel(image, ROAD, "lane_boundaries"), lines, atol=EXACT
  )
  crosswalk = outer(
      range(104, 121),
      [0.5] + [1] * 15 + [0.5],
      range(166, 175),
      [0.5] + [1] * 7 + [0.5],
  )
  np.testing.assert_allclose(
      channel(image, ROAD, "crosswalks"), crosswalk, atol=EXACT
  )
  assert channel(image, ROAD, "lanes_yellow").sum() == 0
  assert channel(image, ROAD, "lanes_red").sum() == 0


def test_lane_and_crosswalk_cover_the_pixel_centres_inside_them():
  image = _rasterize(road_sample(), params=ROAD)
  np.testing.assert_array_equal(channel(image, ROAD, "drivable_area"), LANE)
  np.testing.assert_array_equal(channel(image, ROAD, "lanes_green"), LANE)
  # The 1 px lines span v in [108, 109] and [115, 116]: both rows' centres
  # are on the line's (closed) edges, from u = 46 on.
  lines = outer([108, 109, 115, 116], [1] * 4, range(46, 224), [1] * 178)
  np.testing.assert_array_equal(channel(image, ROAD, "lane_boundaries"), lines)
  # u in [166, 174], v in [104, 120]: the centres on the border included.
  crosswalk = outer(range(104, 121), [1] * 17, range(166, 175), [1] * 9)
  np.testing.assert_array_equal(channel(image, ROAD, "crosswalks"), crosswalk)
  assert channel(image, ROAD, "lanes_yellow").sum() == 0
  assert channel(image, ROAD, "lanes_red").sum() == 0


@pytest.mark.parametrize("angle", [0.1, 0.5, 0.7853982, 1.2, 2.0, 2.9])
def test_a_one_pixel_line_lights_every_column_and_row_it_crosses(angle):
  # Lines at off-grid positions: each column (row) whose centre line crosses
  # the line's axis holds a lit pixel, and every lit centre is inside it.
  size = (40, 40)
  direction = np.array([np.cos(angle), np.sin(angle)], np.float32)
  start = np.array([20.3, 19.8], np.float32) - 8.5 * direction  # in the image
  end = start + 17.0 * direction
  line = raster_map.segment_rectangles(
      jnp.asarray(start), jnp.asarray(end), 1.0, jnp.int32(0)
  )
  runs = jax.jit(lambda r: raster_centre_runs.rectangle_runs(r, 19, size, 1))(
      line
  )
  lit = np.asarray(raster_scanline.coverage([], size, 1, [runs]))[..., 0] > 0
  rows, cols = np.nonzero(lit)
  offset = np.stack([cols, rows], -1) - start
  along = offset @ direction
  across = offset @ np.array([-direction[1], direction[0]])
  assert (np.abs(across) <= 0.5 + 1e-3).all()
  assert ((along >= -1e-3) & (along <= 17.0 + 1e-3)).all()
  low, high = np.minimum(start, end), np.maximum(start, end)
  for col in range(int(np.ceil(low[0])), int(np.floor(high[0])) + 1):
    assert lit[:, col].any(), col
  for row in range(int(np.ceil(low[1])), int(np.floor(high[1])) + 1):
    assert lit[row].any(), row


def mitred_stroke_pieces(points, width):
  """Convex quads (raster coords) of a mitred stroke of a 3-point polyline."""
  points = np.asarray(points, np.float64)
  direction = np.diff(points, axis=0)
  direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
  normal = np.stack([-direction[:, 1], direction[:, 0]], -1) * width / 2
  bisector = normal[0] + normal[1]
  # The mitre reaches width / 2 from both segments: its projection on either
  # normal is that normal.
  mitre = bisector * (normal[0] @ normal[0]) / (bisector @ normal[0])
  first, middle, last = points
  return [
      [first + normal[0], middle + mitre, middle - mitre, first - normal[0]],
      [middle + mitre, last + normal[1], last - normal[1], middle - mitre],
  ]


@pytest.mark.parametrize("width_px", [1.0, 0.5])
def test_boundary_strokes_have_exact_coverage_through_a_bend(width_px):
  # Two boundaries of 3 valid points (of 4) with a 60 degree bend, each line
  # a mitred stroke: no overlap inside the bend, no gap outside it (segment
  # rectangles would leave about width^2 * 1.05 / 8 px^2 uncovered there).
  size = (64, 64)
  params = rasterize.RasterParams(
      raster_size=size,
      pixel_size=1.0,
      map_layers=True,
      map_coverage=True,
      lane_line_width_px=width_px,
  )
  bend = np.float32(
      [[0.3, 10.2], [10.3, 10.2], [15.3, 10.2 + 10.0 * np.sin(np.pi / 3)]]
  )
  left = np.zeros((1, 4, 2), np.float32)
  left[0, :3] = bend
  lane_map = scene_factory.empty_map(num_lanes=1, lane_points=4).replace(
      lane_left=left,
      lane_right=left - np.float32([0.0, 12.7]),
      lane_valid=np.arange(4)[None] < 3,
  )
  channels = rasterize.num_channels(params)
  summed = raster_scanline.coverage(
      [
          raster_scanline.polygon_differences(
              raster_map.boundary_strokes(lane_map, params),
              40,
              size,
              channels,
          )
      ],
      size,
      channels,
  )
  lines = channel(summed, params, "lane_boundaries")
  expected = np.zeros((64, 64))
  for side in (bend, bend - np.float32([0.0, 12.7])):
    # Ego (x, y) -> raster (u, v) = (16 + x, 32 - y) at 1 m per pixel.
    points = np.stack([16 + side[:, 0], 32 - side[:, 1]], -1)
    for piece in mitred_stroke_pieces(points, width_px):
      expected += exact_coverage(piece, size)
  np.testing.assert_allclose(
      lines / raster_scanline.COVERAGE_SCALE, expected, atol=EXACT
  )


@pytest.mark.parametrize(
    "state, lit",
    [
        (structs.LaneLightState.RED, "lanes_red"),
        (structs.LaneLightState.YELLOW, "lanes_yellow"),
        (structs.LaneLightState.UNKNOWN, None),
        (structs.LaneLightState.NO_LIGHT, None),
    ],
)
def test_light_state_lights_its_channel_only(state, lit):
  image = _rasterize(road_sample(state), params=ROAD)
  drivable = channel(image, ROAD, "drivable_area")
  np.testing.assert_array_equal(drivable, LANE)
  for name in ("lanes_green", "lanes_yellow", "lanes_red"):
    expected = drivable if name == lit else np.zeros_like(drivable)
    np.testing.assert_array_equal(channel(image, ROAD, name), expected)


def test_map_padding_and_the_map_switch():
  sample = road_sample()
  empty = sample.replace(map=jax.tree_util.tree_map(jnp.zeros_like, sample.map))
  image = _rasterize(empty, params=ROAD)
  assert np.asarray(image[..., 2:]).sum() == 0
  no_map = ROAD._replace(map_layers=False)
  with_map = _rasterize(sample, params=ROAD)
  np.testing.assert_array_equal(
      _rasterize(sample, params=no_map), with_map[..., :2]
  )


# ------------------------------------------------------- scanline primitives


@pytest.mark.parametrize("dtype", ["bfloat16", "uint8"])
def test_narrow_output_dtypes_hold_the_same_coverage(dtype):
  sample = road_sample(structs.LaneLightState.RED)
  narrow = _rasterize(sample, params=ROAD._replace(output_dtype=dtype))
  assert narrow.dtype == jnp.dtype(dtype)
  wide = np.asarray(_rasterize(sample, params=ROAD))
  assert wide.dtype == np.float32 and 0 < wide.sum()
  assert ((wide > 0) & (wide < 1)).any()  # fractions to store, not only 0/1
  if dtype == "uint8":  # round(255 * coverage), and back to fractions
    np.testing.assert_array_equal(
        narrow, np.round(wide * raster_params.UINT8_FULL_COVERAGE)
    )
    tolerance = 0.5 / raster_params.UINT8_FULL_COVERAGE
  else:
    np.testing.assert_array_equal(narrow, jnp.asarray(wide, dtype))
    tolerance = 2.0**-9
  fraction = raster_params.coverage_fraction(narrow)
  assert fraction.dtype == jnp.float32
  np.testing.assert_allclose(fraction, wide, atol=tolerance)
  np.testing.assert_array_equal(raster_params.coverage_fraction(wide), wide)


@functools.partial(jax.jit, static_argnames=("size", "channels"))
def draw_polygon(vertices, valid, index, size, channels=1):
  """(H, W, C) coverage [px] of one polygon drawn into channel `index`."""
  polygon = raster_scanline.Polygons(vertices, valid, jnp.int32(index))
  diffs = raster_scanline.polygon_differences(polygon, size[0], size, channels)
  return raster_scanline.coverage([diffs], size, channels) / (
      raster_scanline.COVERAGE_SCALE
  )


@pytest.mark.parametrize("winding", [1, -1])
def test_polygon_with_a_valid_prefix_has_exact_coverage(winding):
  size = (40, 30)
  hexagon = np.array(
      [
          (5.2, 10.1),
          (14.3, 3.2),
          (27.7, 6.6),
          (33.1, 17.4),
          (21.8, 26.3),
          (8.4, 22.9),
      ],
      np.float32,
  )[::winding]
  padded = np.concatenate([hexagon, np.zeros((2, 2), np.float32)])
  valid = np.arange(8) < 6
  drawn = np.asarray(draw_polygon(padded, valid, 0, size))[..., 0]
  np.testing.assert_allclose(drawn, exact_coverage(hexagon, size), atol=EXACT)


def test_non_convex_polygons_cover_their_area():
  # An L of three unit-aligned squares: (1..4) x (1..2) and (1..2) x (2..4)
  # in pixel borders, i.e. raster coordinates shifted by -1/2.
  size = (6, 6)
  ell = (
      np.array([(1, 1), (4, 1), (4, 2), (2, 2), (2, 4), (1, 4)], np.float32)
      - 0.5
  )
  drawn = np.asarray(draw_polygon(ell, np.ones(6, bool), 0, size))[..., 0]
  expected = np.zeros((6, 6))
  expected[1, 1:4] = 1
  expected[2:4, 1] = 1
  np.testing.assert_allclose(drawn, expected, atol=EXACT)


def test_rectangles_have_exact_coverage_across_the_borders_and_none_beyond():
  # Seeded boxes of all sizes and headings, many sticking out of the image on
  # some side: coverage matches clipping each pixel, and every pixel the
  # boxes do not reach is exactly 0 (the fixed point leaves no trail).
  size = (24, 20)
  rng = np.random.default_rng(3)
  count = 40
  yaw = rng.uniform(-np.pi, np.pi, count)
  boxes = raster_scanline.Rectangles(
      centre=jnp.asarray(rng.uniform(-4, 28, (count, 2)), jnp.float32),
      direction=jnp.asarray(
          np.stack([np.cos(yaw), np.sin(yaw)], -1), jnp.float32
      ),
      half_extent=jnp.asarray(rng.uniform(0.05, 5, (count, 2)), jnp.float32),
      channel=jnp.arange(count, dtype=jnp.int32),
  )
  drawn = (
      np.asarray(
          jax.jit(
              lambda b: raster_scanline.coverage(
                  [raster_scanline.rectangle_differences(b, 16, size, count)],
                  size,
                  count,
              )
          )(boxes)
      )
      / raster_scanline.COVERAGE_SCALE
  )
  corners = np.asarray(raster_scanline.rectangle_corners(boxes), np.float64)
  for k in range(count):
    exact = exact_coverage(corners[k], size)
    np.testing.assert_allclose(drawn[..., k], exact, atol=EXACT)
    np.testing.assert_array_equal(drawn[..., k][exact == 0], 0)


def test_degenerate_polygons_and_dropped_channels_draw_nothing():
  size = (16, 16)
  square = np.array(
      [(2.0, 2.0), (8.0, 2.0), (8.0, 8.0), (2.0, 8.0)], np.float32
  )
  collinear = np.array(
      [(2.0, 2.0), (5.0, 5.0), (8.0, 8.0), (12.0, 12.0)], np.float32
  )
  assert np.asarray(draw_polygon(square, np.ones(4, bool), 0, size)).sum() == 36
  for vertices, valid, index in [
      (collinear, np.ones(4, bool), 0),
      (square, np.array([1, 1, 0, 0], bool), 0),
      (square, np.ones(4, bool), -1),
      (square, np.ones(4, bool), 1),
  ]:
    assert np.asarray(draw_polygon(vertices, valid, index, size)).sum() == 0


def test_coverage_adds_up_overlaps_per_channel():
  size = (12, 10)
  boxes = raster_scanline.Rectangles(
      centre=jnp.array([[4.0, 5.0], [6.0, 5.0], [6.0, 5.0]]),
      direction=jnp.array([[1.0, 0.0]] * 3),
      half_extent=jnp.array([[2.0, 1.0]] * 3),
      channel=jnp.array([0, 0, 1], jnp.int32),
  )
  summed = np.asarray(
      jax.jit(
          lambda b: raster_scanline.coverage(
              [raster_scanline.rectangle_differences(b, 6, size, 2)], size, 2
          )
      )(boxes)
  )
  summed = summed / raster_scanline.COVERAGE_SCALE
  # Box 0 spans u in [2, 6], box 1 u in [4, 8], both v in [4, 6]: rows 4 and
  # 6 are half covered, row 5 fully; columns likewise.
  row_5 = {
      0: [0, 0, 0.5, 1, 1.5, 2, 1.5, 1, 0.5, 0, 0, 0],
      1: [0, 0, 0, 0, 0.5, 1, 1, 1, 0.5, 0, 0, 0],
  }
  for index, values in row_5.items():
    np.testing.assert_array_equal(summed[5, :, index], values)
    np.testing.assert_array_equal(summed[4, :, index], np.multiply(values, 0.5))
    np.testing.assert_array_equal(summed[6, :, index], np.multiply(values, 0.5))
  assert summed[[0, 1, 2, 3, 7, 8, 9]].sum() == 0


# ------------------------------------------------------------- jit and vmap


def test_rasterize_batch_matches_per_sample_over_any_batch_shape():
  first = still_agents([(10.0, 0.0)], [0.0], [(4.3, 1.7)])
  second = still_agents([(20.0, -4.0)], [1.0], [(4.6, 1.9)])
  stacked = jax.tree_util.tree_map(
      lambda *x: jnp.stack(x).reshape((2, 2) + x[0].shape),
      first,
      second,
      second,
      first,
  )
  batch = jax.jit(rasterize.rasterize_batch, static_argnames="params")(
      stacked, params=BOXES
  )
  assert batch.shape == (2, 2, 224, 224, 6)
  one = np.asarray(_rasterize(first, params=BOXES))
  two = np.asarray(_rasterize(second, params=BOXES))
  np.testing.assert_array_equal(batch[0, 0], one)
  np.testing.assert_array_equal(batch[0, 1], two)
  np.testing.assert_array_equal(batch[1, 0], two)
  np.testing.assert_array_equal(batch[1, 1], one)
  # rasterize_batch loops over samples on CPU; a vmap of rasterize (what it
  # does on accelerators) gives the same.
  flat = jax.tree_util.tree_map(
      lambda x: x.reshape((4,) + x.shape[2:]), stacked
  )
  vmapped = jax.jit(
      jax.vmap(functools.partial(rasterize.rasterize, params=BOXES))
  )(flat)
  np.testing.assert_array_equal(
      vmapped, np.asarray(batch).reshape(vmapped.shape)
  )


def test_shape_builders_can_be_jitted_and_place_the_road():
  params = ROAD  # history 0: agents_0, ego_0, then the map from channel 2
  got = jax.jit(
      lambda s: dict(
          boxes=raster_boxes.box_rectangles(s, params),
          states=raster_map.lane_state_channel(s.map.lane_state, params),
          quads=raster_map.lane_quads(s.map, params),
          lines=raster_map.boundary_lines(s.map, params),
          crosswalks=raster_map.crosswalk_polygons(s.map, params),
      )
  )(road_sample())
  # Agents at ego x = 7.5, 17.5, 27.5, y = 3.5; slot 3 is padding; the ego last.
  boxes = got["boxes"]
  np.testing.assert_allclose(
      boxes.centre[:, 0],
      [(71, 105), (91, 105), (111, 105), (56, 112), (56, 112)],
  )
  np.testing.assert_array_equal(boxes.channel[:, 0], [0, 0, 0, -1, 1])
  np.testing.assert_allclose(boxes.direction[[0, 4], 0], [(1, 0), (1, 0)])
  np.testing.assert_allclose(
      boxes.half_extent[[0, 4], 0], [(4.5, 1.9), (4.87, 1.85)], rtol=1e-6
  )
  np.testing.assert_array_equal(got["states"], [5, 2, 2, 2])
  quads = got["quads"]
  np.testing.assert_allclose(
      quads.vertices[0, 0], [(46, 108.5), (66, 108.5), (66, 115.5), (46, 115.5)]
  )
  np.testing.assert_array_equal(quads.channel[0], 5)
  np.testing.assert_array_equal(quads.channel[1:], -1)
  lines = got["lines"]
  np.testing.assert_allclose(lines.centre[:, 0, 0], [(56, 108.5), (56, 115.5)])
  np.testing.assert_allclose(lines.half_extent[0, 0, 0], (10.0, 0.5))
  np.testing.assert_array_equal(lines.channel[:, 0], 3)
  np.testing.assert_array_equal(lines.channel[:, 1:], -1)
  crosswalks = got["crosswalks"]
  np.testing.assert_allclose(
      crosswalks.vertices[0, :4],
      [(166, 120), (174, 120), (174, 104), (166, 104)],
  )
  np.testing.assert_array_equal(crosswalks.channel, [4, -1])


def test_scanline_functions_can_be_jitted():
  size = (12, 10)
  direction = np.array([0.6, -0.8], np.float32)
  normal = np.array([0.8, 0.6], np.float32)
  rectangle = np.array(
      [
          (4.1, 5.2) + sign_a * 2.0 * direction + sign_b * 1.0 * normal
          for sign_a, sign_b in ((1, 1), (-1, 1), (-1, -1), (1, -1))
      ],
      np.float32,
  )
  square = np.array(
      [(2.0, 2.0), (8.0, 2.0), (8.0, 8.0), (2.0, 8.0)], np.float32
  )

  @jax.jit
  def draw(centre, direction, half, square):
    zero = jnp.array([0])
    rect = raster_scanline.rectangle_differences(
        raster_scanline.Rectangles(centre, direction, half, zero), 6, size, 1
    )
    poly = raster_scanline.polygon_differences(
        raster_scanline.Polygons(square, jnp.ones((1, 4), bool), zero),
        8,
        size,
        1,
    )
    return raster_scanline.coverage([rect, poly], size, 1)

  summed = np.asarray(
      draw(
          jnp.array([[4.1, 5.2]]),
          direction[None],
          jnp.array([[2.0, 1.0]]),
          square[None],
      )
  )[..., 0]
  expected = exact_coverage(rectangle, size) + exact_coverage(square, size)
  np.testing.assert_allclose(
      summed / raster_scanline.COVERAGE_SCALE, expected, atol=EXACT
  )


@pytest.mark.parametrize("pairs_per_step", [1, 7, 64, 4096])
def test_pair_loop_matches_windows_at_any_step_with_empty_edges(pairs_per_step):
  """`raster_pairs` gives the windows' coverage to the bit, whatever the step.

  Half the polygons draw nothing (dropped channel, too few vertices, wholly
  outside the image), so many edges own no pairs between those that do, and
  the last polygon draws (edges that own none come before the end); the step
  sizes put step boundaries inside edges, on them, and past the end.
  """
  rng = np.random.default_rng(5)
  size, channels, count, points = (40, 30), 2, 24, 6
  centre = rng.uniform(-10, 50, (count, 1, 2))
  centre[-1] = (20.0, 15.0)
  angle = np.sort(rng.uniform(0, 2 * np.pi, (count, points)), -1)
  radius = rng.uniform(0.3, 6.0, (count, points))
  vertices = centre + radius[..., None] * np.stack(
      [np.cos(angle), np.sin(angle)], -1
  )
  valid = np.arange(points) < rng.integers(2, points + 1, (count, 1))
  valid[-1] = True
  channel = np.where(rng.random(count) < 0.3, -1, rng.integers(0, 2, count))
  channel[-1] = 1
  polygons = raster_scanline.Polygons(
      jnp.asarray(vertices, jnp.float32),
      jnp.asarray(valid),
      jnp.asarray(channel, jnp.int32),
  )
  windows = raster_scanline.coverage(
      [raster_scanline.polygon_differences(polygons, size[0], size, channels)],
      size,
      channels,
  )
  edges = raster_pairs.concatenated(
      [
          raster_scanline.polygon_edges(
              polygons.vertices,
              polygons.vertex_valid,
              polygons.channel,
              channels,
          )
      ]
  )
  _, pairs = raster_pairs.edge_columns(edges, size)
  assert int(jnp.sum(pairs == 0)) > 20 and int(jnp.sum(pairs)) > 100
  image = raster_pairs.add_edge_entries(
      raster_scanline.difference_image([], size, channels),
      edges,
      size,
      channels,
      pairs_per_step=pairs_per_step,
  )
  looped = raster_scanline.summed_coverage(image, size, channels)
  assert int(jnp.max(windows)) > 0
  np.testing.assert_array_equal(looped, windows)
