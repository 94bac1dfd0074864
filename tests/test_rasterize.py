"""Exact-value tests of the BEV rasterizer.

Expected pixels are derived by hand from the l5kit convention: an ego-frame
point (x, y) is at continuous pixel (u, v) = (cx W + x / s, (1 - cy) H - y / s),
and pixel (row, col) is covered when its centre (col + 0.5, row + 0.5) lies in
the shape. With the defaults (224 x 224, s = 0.5 m, (0.25, 0.5)) the ego is at
(u, v) = (56, 112). Box dimensions are chosen so that no pixel centre lies on
an edge, except where a test says so.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from avplan_jax.data import samples as samples_lib
from avplan_jax.data import structs
from avplan_jax.pipeline import raster_boxes
from avplan_jax.pipeline import raster_map
from avplan_jax.pipeline import raster_params
from avplan_jax.pipeline import raster_scanline
from avplan_jax.pipeline import rasterize
from configs import base
from tests import scene_factory

HISTORY = 2
BOXES = rasterize.RasterParams(history_frames=HISTORY, map_layers=False)
_rasterize = jax.jit(rasterize.rasterize, static_argnames="params")


def box_sample(agent_xy, agent_yaw, agent_extent, agent_valid,
               ego_valid=True) -> structs.Sample:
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
      scene_index=np.int32(0), frame_index=np.int32(0), ego_pose=zeros(3),
      ego_extent=np.float32([structs.EGO_LENGTH_M, structs.EGO_WIDTH_M]),
      ego_history_xy=zeros((frames, 2)), ego_history_yaw=zeros(frames),
      ego_history_valid=np.full(frames, ego_valid),
      ego_future_xy=zeros((3, 2)), ego_future_yaw=zeros(3),
      ego_future_valid=np.ones(3, bool),
      agent_xy=agent_xy, agent_yaw=np.asarray(agent_yaw, np.float32),
      agent_extent=np.asarray(agent_extent, np.float32),
      agent_velocity=zeros((n, 2)),
      agent_label=np.full(n, structs.L5_LABEL_INDEX["CAR"], np.int32),
      agent_track_id=np.arange(n, dtype=np.int32),
      agent_valid=np.asarray(agent_valid, bool),
      agent_future_xy=zeros((n, 3, 2)), agent_future_yaw=zeros((n, 3)),
      agent_future_valid=np.zeros((n, 3), bool),
      map=scene_factory.empty_map(num_lanes=2, lane_points=4, num_crosswalks=1,
                                  crosswalk_points=4))


def still_agents(xy, yaw, extent, valid=None):
  """Agents standing at xy (N, 2) with yaw (N,), valid in every frame."""
  xy = np.asarray(xy, np.float32)
  frames = HISTORY + 1
  valid = np.ones((len(xy), frames), bool) if valid is None else valid
  return box_sample(np.repeat(xy[:, None], frames, 1),
                    np.repeat(np.asarray(yaw, np.float32)[:, None], frames, 1),
                    extent, valid)


def channel(image, params, name):
  return np.asarray(image[..., rasterize.channel_index(params, name)])


def pixels(mask):
  """Set of (row, col) of the true entries of a (H, W) mask."""
  return set(zip(*np.nonzero(mask)))


def brute_force_box(centre_xy, yaw, extent, params, margin=1e-2):
  """(H, W) pixels whose centre is inside the box, found pixel by pixel.

  Also returns a mask of pixels within `margin` px of an edge, where a float32
  rasterizer may legitimately decide either way.
  """
  width, height = params.raster_size
  cx, cy = params.ego_center
  cols, rows = np.meshgrid(np.arange(width), np.arange(height))
  x = (cols + 0.5 - cx * width) * params.pixel_size - centre_xy[0]
  y = ((1 - cy) * height - rows - 0.5) * params.pixel_size - centre_xy[1]
  along = np.cos(yaw) * x + np.sin(yaw) * y
  across = -np.sin(yaw) * x + np.cos(yaw) * y
  slack = np.minimum(extent[0] / 2 - np.abs(along), extent[1] / 2 - np.abs(across))
  slack_px = slack / params.pixel_size
  return slack_px >= 0, np.abs(slack_px) < margin


# ------------------------------------------------------------ params, channels


def test_channel_names_order_and_count():
  with_map = rasterize.RasterParams(history_frames=2, map_layers=True)
  assert rasterize.channel_names(with_map) == (
      "agents_0", "agents_1", "agents_2", "ego_0", "ego_1", "ego_2",
      "drivable_area", "lane_boundaries", "crosswalks", "lanes_green",
      "lanes_yellow", "lanes_red")
  assert rasterize.num_channels(with_map) == 12
  assert rasterize.num_channels(BOXES) == 6
  assert rasterize.channel_index(with_map, "lanes_red") == 11
  with pytest.raises(ValueError, match="'crosswalks' is not drawn"):
    rasterize.channel_index(BOXES, "crosswalks")


def test_params_from_base_config_are_the_defaults_and_hashable():
  params = rasterize.RasterParams.from_config(base.get_config().raster)
  assert params == rasterize.RasterParams()
  assert hash(params) == hash(rasterize.RasterParams())


@pytest.mark.parametrize("field, value, message", [
    ("pixel_size", 0.0, "config.raster.pixel_size must be a positive number"),
    ("history_frames", -1, "config.raster.history_frames must be an integer"),
    ("size", (224, 0), "config.raster.size must be positive"),
    ("ego_center", (0.25,), "config.raster.ego_center must hold 2 values"),
])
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
  got = raster_params.ego_to_pixel(jnp.array([[0.0, 0.0], [10.0, -3.0]]), params)
  np.testing.assert_allclose(got, [[56.0, 112.0], [76.0, 118.0]])


# ------------------------------------------------------------------ boxes


def test_agent_at_10m_ahead_and_ego_land_where_l5kit_puts_them():
  sample = still_agents([(10.0, 0.0)], [0.0], [(4.3, 1.7)])
  image = _rasterize(sample, params=BOXES)
  # x in 10 +- 2.15 -> u in 76 +- 4.3 -> columns 72..79 (centres 72.5..79.5);
  # y in +-0.85 -> v in 112 -+ 1.7 -> rows 110..113.
  expected = {(r, c) for r in range(110, 114) for c in range(72, 80)}
  assert pixels(channel(image, BOXES, "agents_0")) == expected
  assert (112, 76) in expected  # column cx W + 10 / s, row (1 - cy) H
  # Ego 4.87 x 1.85 m at the origin: u in 56 +- 4.87, v in 112 +- 1.85.
  ego = {(r, c) for r in range(110, 114) for c in range(51, 61)}
  assert pixels(channel(image, BOXES, "ego_0")) == ego
  assert image.dtype == jnp.float32 and set(np.unique(image)) == {0.0, 1.0}


@pytest.mark.parametrize("yaw", [0.0, 0.4, -2.3])
def test_box_covers_its_area_in_pixels(yaw):
  extent = np.array([4.6, 1.9])
  centre = np.array([12.1, -3.3])
  sample = still_agents([centre], [yaw], [extent])
  drawn = channel(_rasterize(sample, params=BOXES), BOXES, "agents_0")
  area_px = extent.prod() / BOXES.pixel_size ** 2
  perimeter_px = 2 * extent.sum() / BOXES.pixel_size
  assert abs(drawn.sum() - area_px) <= perimeter_px + 4
  # And exactly the pixels whose centres are inside, away from the edges.
  inside, on_edge = brute_force_box(centre, yaw, extent, BOXES)
  np.testing.assert_array_equal(drawn[~on_edge], inside[~on_edge])


def test_translation_by_whole_pixels_shifts_the_image_exactly():
  # Binary-exact positions: 3 px to the right (+x) and 2 px down (-y).
  before = still_agents([(10.25, 2.125)], [0.3], [(4.6, 1.9)])
  after = still_agents([(10.25 + 1.5, 2.125 - 1.0)], [0.3], [(4.6, 1.9)])
  moved = channel(_rasterize(after, params=BOXES), BOXES, "agents_0")
  original = channel(_rasterize(before, params=BOXES), BOXES, "agents_0")
  assert original.sum() > 0
  np.testing.assert_array_equal(moved, np.roll(original, (2, 3), axis=(0, 1)))


def test_quarter_turn_transposes_the_footprint():
  # Centred on the pixel corner (u, v) = (76, 112): the footprint is symmetric
  # and a quarter turn swaps its rows and columns around that corner.
  def footprint(yaw):
    sample = still_agents([(10.0, 0.0)], [yaw], [(3.3, 1.7)])
    image = channel(_rasterize(sample, params=BOXES), BOXES, "agents_0")
    return image[112 - 8:112 + 8, 76 - 8:76 + 8]

  lengthwise, turned = footprint(0.0), footprint(np.pi / 2)
  # 3.3 x 1.7 m = 6.6 x 3.4 px around the corner: centres at +-0.5, +-1.5,
  # +-2.5 px along (6 columns) and +-0.5, +-1.5 px across (4 rows).
  assert lengthwise.sum() == 6 * 4
  np.testing.assert_array_equal(turned, lengthwise.T)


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
      channel(_rasterize(now, params=BOXES), BOXES, "agents_0"))
  assert channel(image, BOXES, "agents_1").sum() == 0
  np.testing.assert_array_equal(
      channel(image, BOXES, "agents_2"),
      channel(_rasterize(two_ago, params=BOXES), BOXES, "agents_0"))


def test_outside_and_masked_agents_leave_no_trace():
  base_sample = still_agents([(10.0, 0.0)], [0.0], [(4.3, 1.7)])
  valid = np.ones((3, HISTORY + 1), bool)
  valid[2] = False  # masked: a real-looking box that must not draw
  crowded = still_agents([(10.0, 0.0), (500.0, 3.0), (20.0, 5.0)],
                         [0.0, 0.0, 0.7], [(4.3, 1.7), (4.3, 1.7), (4.5, 2.0)],
                         valid)
  np.testing.assert_array_equal(
      np.asarray(_rasterize(crowded, params=BOXES)),
      np.asarray(_rasterize(base_sample, params=BOXES)))


def test_overlapping_boxes_draw_their_union():
  pair = still_agents([(10.0, 0.0), (11.5, 0.5)], [0.0, 0.6],
                      [(4.3, 1.7), (4.3, 1.7)])
  one = still_agents([(10.0, 0.0)], [0.0], [(4.3, 1.7)])
  other = still_agents([(11.5, 0.5)], [0.6], [(4.3, 1.7)])
  def agents(sample):
    return channel(_rasterize(sample, params=BOXES), BOXES, "agents_0") > 0
  np.testing.assert_array_equal(agents(pair), agents(one) | agents(other))


def test_largest_boxes_are_drawn_in_full_and_the_rest_are_cut_not_smeared():
  bus = ((5.0, -20.0), 0.5, np.array([18.0, 2.5]))
  cars = [((30.0, 10.0), 0.0, np.array([4.3, 1.7]))] * 3
  agents = [bus] + cars
  sample = still_agents([a[0] for a in agents], [a[1] for a in agents],
                        [a[2] for a in agents])
  inside, on_edge = brute_force_box(np.array(bus[0]), bus[1], bus[2], BOXES)
  full = channel(_rasterize(sample, params=BOXES), BOXES, "agents_0")
  bus_area = full[:, :] * (np.arange(224)[:, None] > 112)  # cars are at y > 0
  np.testing.assert_array_equal(bus_area[~on_edge], inside[~on_edge])
  # With no large-box slots the bus gets the 7 m window: cut, never smeared.
  no_large = BOXES._replace(max_large_boxes=0)
  cut = channel(_rasterize(sample, params=no_large), no_large, "agents_0")
  cut = cut * (np.arange(224)[:, None] > 112)
  assert 0 < cut.sum() < inside.sum() and not (cut.astype(bool) & ~inside).any()


def test_windows_start_at_the_left_edge_of_the_image():
  # An 18 m bus centred 30 m behind the ego spans u in [-22, 14]: even on the
  # 15-column common window its visible part (columns 0..13) is drawn in full.
  no_large = BOXES._replace(max_large_boxes=0)
  extent = np.array([18.0, 2.5])
  sample = still_agents([(-30.0, 10.1)], [0.0], [extent])
  drawn = channel(_rasterize(sample, params=no_large), no_large, "agents_0")
  inside, on_edge = brute_force_box(np.array([-30.0, 10.1]), 0.0, extent,
                                    no_large)
  assert inside.sum() == 14 * 5
  np.testing.assert_array_equal(drawn[~on_edge], inside[~on_edge])


def test_too_short_a_history_names_the_config_fields():
  sample = still_agents([(10.0, 0.0)], [0.0], [(4.3, 1.7)])
  with pytest.raises(ValueError, match="config.raster.history_frames=5"):
    rasterize.rasterize(sample, BOXES._replace(history_frames=5))


# ------------------------------------------------------------------- map

ROAD = rasterize.RasterParams(max_lane_quad_extent_m=12.0, max_lane_segment_m=11.0)
ROAD_SHAPE = samples_lib.SampleShape(history_frames=0, future_frames=12,
                                     max_agents=4, max_lanes=4, max_crosswalks=2)


def road_sample(lane_state=structs.LaneLightState.GREEN):
  """Frame 5 of the straight road: the ego at scene x = 5, so the lane spans
  ego x in [-5, 145] (u in [46, 346]) and y in [-1.75, 1.75] (v in [108.5,
  115.5], row centres 108.5 and 115.5 on its edges); the crosswalk spans x in
  [55, 59], y in [-4, 4] (u in [166, 174], v in [104, 120])."""
  scene = scene_factory.straight_road_scene()
  scene = scene.replace(lane_state=np.where(
      np.arange(4) == 0, np.int32(lane_state), scene.lane_state))
  batch = samples_lib.samples_at_frames(scene, jnp.array([5]), ROAD_SHAPE)
  return jax.tree_util.tree_map(lambda x: x[0], batch)


def test_lane_and_crosswalk_land_where_the_polylines_are():
  image = _rasterize(road_sample(), params=ROAD)
  lane = {(r, c) for r in range(108, 116) for c in range(46, 224)}
  assert pixels(channel(image, ROAD, "drivable_area")) == lane
  assert pixels(channel(image, ROAD, "lanes_green")) == lane
  # 1 px lines centred on rows 108 and 115, from half a pixel before the lane.
  lines = {(r, c) for r in (108, 115) for c in range(45, 224)}
  assert pixels(channel(image, ROAD, "lane_boundaries")) == lines
  crosswalk = {(r, c) for r in range(104, 120) for c in range(166, 174)}
  assert pixels(channel(image, ROAD, "crosswalks")) == crosswalk
  assert channel(image, ROAD, "lanes_yellow").sum() == 0
  assert channel(image, ROAD, "lanes_red").sum() == 0


@pytest.mark.parametrize("state, lit", [
    (structs.LaneLightState.RED, "lanes_red"),
    (structs.LaneLightState.YELLOW, "lanes_yellow"),
    (structs.LaneLightState.UNKNOWN, None),
    (structs.LaneLightState.NO_LIGHT, None),
])
def test_light_state_lights_its_channel_only(state, lit):
  image = _rasterize(road_sample(state), params=ROAD)
  drivable = channel(image, ROAD, "drivable_area")
  assert drivable.sum() == 8 * 178
  for name in ("lanes_green", "lanes_yellow", "lanes_red"):
    expected = drivable if name == lit else np.zeros_like(drivable)
    np.testing.assert_array_equal(channel(image, ROAD, name), expected)


def test_map_padding_and_the_map_switch():
  sample = road_sample()
  empty = sample.replace(map=jax.tree_util.tree_map(
      jnp.zeros_like, sample.map))
  image = _rasterize(empty, params=ROAD)
  assert np.asarray(image[..., 2:]).sum() == 0
  no_map = ROAD._replace(map_layers=False)
  with_map = _rasterize(sample, params=ROAD)
  np.testing.assert_array_equal(_rasterize(sample, params=no_map),
                                with_map[..., :2])


# ------------------------------------------------------- scanline primitives


@pytest.mark.parametrize("dtype", ["bfloat16", "uint8"])
def test_narrow_output_dtypes_hold_the_same_raster(dtype):
  sample = road_sample(structs.LaneLightState.RED)
  narrow = rasterize.rasterize(sample, ROAD._replace(output_dtype=dtype))
  assert narrow.dtype == jnp.dtype(dtype)
  wide = rasterize.rasterize(sample, ROAD)
  assert wide.dtype == jnp.float32 and wide.sum() > 0
  np.testing.assert_array_equal(np.asarray(narrow, np.float32), np.asarray(wide))


def brute_force_polygon(vertices, raster_size, margin=1e-2):
  """Pixels whose centre is inside a convex polygon (either winding)."""
  width, height = raster_size
  cols, rows = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
  ends = np.roll(vertices, -1, axis=0)
  area = np.sum(vertices[:, 0] * ends[:, 1] - ends[:, 0] * vertices[:, 1])
  slack = np.inf
  for p, q in zip(vertices, ends):
    edge = (q - p) * np.sign(area)
    # Distance to the left of the (counter-clockwise) edge, in pixels.
    distance = (edge[0] * (rows - p[1]) - edge[1] * (cols - p[0])) / np.hypot(
        *edge)
    slack = np.minimum(slack, distance)
  return slack >= 0, np.abs(slack) < margin


@pytest.mark.parametrize("winding", [1, -1])
def test_polygon_with_a_valid_prefix_matches_brute_force(winding):
  size = (40, 30)
  hexagon = np.array([(5.2, 10.1), (14.3, 3.2), (27.7, 6.6), (33.1, 17.4),
                      (21.8, 26.3), (8.4, 22.9)], np.float32)[::winding]
  padded = np.concatenate([hexagon, np.zeros((2, 2), np.float32)])
  valid = np.arange(8) < 6
  counts = draw_polygon(padded, valid, 0, size)
  inside, on_edge = brute_force_polygon(hexagon, size)
  drawn = np.asarray(counts[..., 0]) != 0
  np.testing.assert_array_equal(drawn[~on_edge], inside[~on_edge])


@functools.partial(jax.jit, static_argnames=("size", "channels"))
def draw_polygon(vertices, valid, index, size, channels=1):
  polygon = raster_scanline.Polygons(vertices, valid, jnp.int32(index))
  diffs = raster_scanline.polygon_differences(polygon, size[0], size, channels)
  return raster_scanline.coverage_counts([diffs], size, channels)


def test_degenerate_polygons_and_dropped_channels_draw_nothing():
  size = (16, 16)
  square = np.array([(2.0, 2.0), (8.0, 2.0), (8.0, 8.0), (2.0, 8.0)],
                    np.float32)
  collinear = np.array([(2.0, 2.0), (5.0, 5.0), (8.0, 8.0), (12.0, 12.0)],
                       np.float32)
  assert np.asarray(draw_polygon(square, np.ones(4, bool), 0, size)).sum() == 36
  for vertices, valid, index in [(collinear, np.ones(4, bool), 0),
                                 (square, np.array([1, 1, 0, 0], bool), 0),
                                 (square, np.ones(4, bool), -1),
                                 (square, np.ones(4, bool), 1)]:
    assert np.asarray(draw_polygon(vertices, valid, index, size)).sum() == 0


def test_counts_add_up_overlaps_per_channel():
  size = (12, 10)
  boxes = raster_scanline.Rectangles(
      centre=jnp.array([[4.0, 5.0], [6.0, 5.0], [6.0, 5.0]]),
      direction=jnp.array([[1.0, 0.0]] * 3),
      half_extent=jnp.array([[2.0, 1.0]] * 3),
      channel=jnp.array([0, 0, 1], jnp.int32))
  counts = np.asarray(jax.jit(lambda b: raster_scanline.coverage_counts(
      [raster_scanline.rectangle_differences(b, 6, size, 2)], size, 2))(boxes))
  # Box 0 covers columns 2..5, box 1 columns 4..7, both rows 4..5.
  np.testing.assert_array_equal(counts[4, :, 0],
                                [0, 0, 1, 1, 2, 2, 1, 1, 0, 0, 0, 0])
  np.testing.assert_array_equal(counts[4, :, 1],
                                [0, 0, 0, 0, 1, 1, 1, 1, 0, 0, 0, 0])
  assert counts[[0, 1, 2, 3, 6, 7, 8, 9]].sum() == 0


# ------------------------------------------------------------- jit and vmap


def test_rasterize_batch_matches_per_sample_over_any_batch_shape():
  first = still_agents([(10.0, 0.0)], [0.0], [(4.3, 1.7)])
  second = still_agents([(20.0, -4.0)], [1.0], [(4.6, 1.9)])
  stacked = jax.tree_util.tree_map(
      lambda *x: jnp.stack(x).reshape((2, 2) + x[0].shape),
      first, second, second, first)
  batch = jax.jit(rasterize.rasterize_batch, static_argnames="params")(
      stacked, params=BOXES)
  assert batch.shape == (2, 2, 224, 224, 6)
  one = np.asarray(_rasterize(first, params=BOXES))
  two = np.asarray(_rasterize(second, params=BOXES))
  np.testing.assert_array_equal(batch[0, 0], one)
  np.testing.assert_array_equal(batch[0, 1], two)
  np.testing.assert_array_equal(batch[1, 0], two)
  np.testing.assert_array_equal(batch[1, 1], one)
  # rasterize_batch loops over samples on CPU; a vmap of rasterize (what it
  # does on accelerators) gives the same.
  flat = jax.tree_util.tree_map(lambda x: x.reshape((4,) + x.shape[2:]), stacked)
  vmapped = jax.jit(jax.vmap(functools.partial(rasterize.rasterize,
                                               params=BOXES)))(flat)
  np.testing.assert_array_equal(vmapped, np.asarray(batch).reshape(vmapped.shape))


def test_shape_builders_can_be_jitted_and_place_the_road():
  params = ROAD  # history 0: agents_0, ego_0, then the map from channel 2
  got = jax.jit(lambda s: dict(
      boxes=raster_boxes.box_rectangles(s, params),
      diagonals=raster_boxes.box_diagonals(s),
      largest=raster_boxes.largest_boxes(raster_boxes.box_diagonals(s), 2),
      states=raster_map.lane_state_channel(s.map.lane_state, params),
      quads=raster_map.lane_quads(s.map, params),
      lines=raster_map.boundary_lines(s.map, params),
      crosswalks=raster_map.crosswalk_polygons(s.map, params),
  ))(road_sample())
  # Agents at ego x = 7.5, 17.5, 27.5, y = 3.5; slot 3 is padding; the ego last.
  boxes = got["boxes"]
  np.testing.assert_allclose(boxes.centre[:, 0], [(71, 105), (91, 105),
                                                  (111, 105), (56, 112),
                                                  (56, 112)])
  np.testing.assert_array_equal(boxes.channel[:, 0], [0, 0, 0, -1, 1])
  np.testing.assert_allclose(boxes.direction[[0, 4], 0], [(1, 0), (1, 0)])
  np.testing.assert_allclose(boxes.half_extent[[0, 4], 0],
                             [(4.5, 1.9), (4.87, 1.85)], rtol=1e-6)
  car, ego = np.hypot(4.5, 1.9), np.hypot(4.87, 1.85)
  np.testing.assert_allclose(got["diagonals"], [car, car, car, 0, ego],
                             rtol=1e-6)
  large, is_large = got["largest"]
  assert large[0] == 4 and is_large.sum() == 2 and is_large[large].all()
  np.testing.assert_array_equal(got["states"], [5, 2, 2, 2])
  quads = got["quads"]
  np.testing.assert_allclose(quads.vertices[0, 0], [(46, 108.5), (66, 108.5),
                                                   (66, 115.5), (46, 115.5)])
  np.testing.assert_array_equal(quads.channel[0], 5)
  np.testing.assert_array_equal(quads.channel[1:], -1)
  lines = got["lines"]
  np.testing.assert_allclose(lines.centre[:, 0, 0], [(56, 108.5), (56, 115.5)])
  np.testing.assert_allclose(lines.half_extent[0, 0, 0], (10.5, 0.5))
  np.testing.assert_array_equal(lines.channel[:, 0], 3)
  np.testing.assert_array_equal(lines.channel[:, 1:], -1)
  crosswalks = got["crosswalks"]
  np.testing.assert_allclose(crosswalks.vertices[0, :4], [(166, 120), (174, 120),
                                                         (174, 104), (166, 104)])
  np.testing.assert_array_equal(crosswalks.channel, [4, -1])


def test_scanline_functions_can_be_jitted():
  size = (12, 10)
  direction = np.array([0.6, -0.8], np.float32)
  normal = np.array([0.8, 0.6], np.float32)
  rectangle = np.array([(4.1, 5.2) + sign_a * 2.0 * direction
                        + sign_b * 1.0 * normal
                        for sign_a, sign_b in ((1, 1), (-1, 1), (-1, -1),
                                               (1, -1))], np.float32)
  square = np.array([(2.0, 2.0), (8.0, 2.0), (8.0, 8.0), (2.0, 8.0)],
                    np.float32)

  @jax.jit
  def draw(centre, direction, half, square):
    zero = jnp.array([0])
    rect = raster_scanline.rectangle_differences(
        raster_scanline.Rectangles(centre, direction, half, zero), 6, size, 1)
    poly = raster_scanline.polygon_differences(
        raster_scanline.Polygons(square, jnp.ones((1, 4), bool), zero), 7, size,
        1)
    return raster_scanline.coverage_counts([rect, poly], size, 1)

  counts = np.asarray(draw(jnp.array([[4.1, 5.2]]), direction[None],
                           jnp.array([[2.0, 1.0]]), square[None]))[..., 0]
  in_rectangle, edge_1 = brute_force_polygon(rectangle, size)
  in_square, edge_2 = brute_force_polygon(square, size)
  expected = in_rectangle.astype(int) + in_square
  away = ~(edge_1 | edge_2)
  np.testing.assert_array_equal(counts[away], expected[away])
