"""Tests of the raster pictures and of the frame rendering behind `experiments.render`."""

import dataclasses

import numpy as np
import pytest
from PIL import Image

from avplan_jax.data import structs
from avplan_jax.pipeline.raster import rasterize
from avplan_jax.plots import raster_image
from avplan_jax.testing import scene_factory
from configs import base

PARAMS = rasterize.RasterParams(
    raster_size=(64, 48), pixel_size=1.0, history_frames=2, map_layers=True
)


def one_channel(name, rows=slice(10, 12), cols=slice(20, 22)):
  """(H, W, C) raster with a 2 x 2 square set in channel `name` only."""
  width, height = PARAMS.raster_size
  image = np.zeros((height, width, rasterize.num_channels(PARAMS)), np.float32)
  image[rows, cols, rasterize.channel_index(PARAMS, name)] = 1.0
  return image


@pytest.mark.parametrize(
    "name, colour",
    [
        ("drivable_area", raster_image.MAP_LAYERS[0][1]),
        ("lane_boundaries", raster_image.MAP_LAYERS[5][1]),
        ("agents_0", raster_image.AGENT_COLOUR),
        ("ego_0", raster_image.EGO_COLOUR),
    ],
)
def test_opaque_layers_paint_their_colour_over_the_background(name, colour):
  rgb = raster_image.raster_to_rgb(one_channel(name), PARAMS)
  assert rgb.shape == (48, 64, 3) and rgb.dtype == np.float32
  np.testing.assert_allclose(rgb[10, 20], colour, rtol=1e-6)
  np.testing.assert_allclose(rgb[30, 40], raster_image.BACKGROUND, rtol=1e-6)


def test_older_boxes_are_fainter_and_the_current_box_is_on_top():
  old = raster_image.raster_to_rgb(one_channel("agents_2"), PARAMS)[10, 20]
  alpha = raster_image.OLDEST_FRAME_OPACITY
  expected = (1 - alpha) * np.float32(raster_image.BACKGROUND) + alpha * (
      np.float32(raster_image.AGENT_COLOUR)
  )
  np.testing.assert_allclose(old, expected, rtol=1e-6)
  both = one_channel("agents_2") + one_channel("ego_0")
  np.testing.assert_allclose(
      raster_image.raster_to_rgb(both, PARAMS)[10, 20],
      raster_image.EGO_COLOUR,
      rtol=1e-6,
  )
  assert raster_image.history_opacity(1, 2) == pytest.approx(
      1 - (1 - alpha) / 2
  )


def test_a_raster_of_other_settings_is_refused():
  with pytest.raises(ValueError, match="raster has 3 channels"):
    raster_image.raster_to_rgb(np.zeros((48, 64, 3)), PARAMS)


@dataclasses.dataclass
class OneSceneSource:
  """The smallest `SceneSource`: a list of scenes in memory."""

  scenes: list
  path: str = "memory"

  @property
  def num_scenes(self):
    return len(self.scenes)

  def read_scene(self, index):
    return self.scenes[index]


def small_config():
  config = base.get_config()
  with config.unlocked():
    config.data.history_frames = 2
    config.data.max_agents = 4
    config.data.max_lanes = 4
    config.data.max_crosswalks = 2
    config.raster.size = (64, 48)
    config.raster.pixel_size = 1.0
    config.raster.history_frames = 2
    config.raster.max_lane_quad_extent_m = 12.0
    config.raster.max_lane_segment_m = 11.0
  return config


def test_render_writes_the_picture_and_the_raw_channels(tmp_path):
  config = small_config()
  source = OneSceneSource([scene_factory.straight_road_scene()])
  out = str(tmp_path / "frames" / "frame.png")
  image = raster_image.render_scene_frame(source, 0, 5, config, out)
  params = rasterize.RasterParams.from_config(config.raster)
  assert image.shape == (48, 64, rasterize.num_channels(params))
  np.testing.assert_array_equal(np.load(raster_image.channels_path(out)), image)
  picture = np.asarray(Image.open(out))
  assert picture.shape == (48, 64, 3)
  np.testing.assert_array_equal(
      picture, np.round(raster_image.raster_to_rgb(image, params) * 255)
  )
  # Ego box at (u, v) = (16, 24) +- (2.435, 0.925), centred in pixel (24, 16):
  # columns 14 and 18 0.935 covered, 15..17 fully; rows 23 and 25 0.425.
  ego = image[..., rasterize.channel_index(params, "ego_0")]
  expected = np.zeros((48, 64))
  expected[23:26, 14:19] = np.outer([0.425, 1, 0.425], [0.935, 1, 1, 1, 0.935])
  np.testing.assert_allclose(ego, expected, atol=1e-4)
  # The first agent, 7.5 m ahead and 3.5 m left (v in 20.5 +- 0.95), is
  # drawn; so is the lane.
  np.testing.assert_allclose(
      image[20:22, 24, rasterize.channel_index(params, "agents_0")],
      0.95,
      atol=1e-4,
  )
  assert image[24, 40, rasterize.channel_index(params, "lanes_green")] == 1.0


@pytest.mark.parametrize(
    "scene, frame, message",
    [
        (1, 0, "--scene=1 is out of range"),
        (0, 40, "--frame=40 is out of range"),
    ],
)
def test_render_names_a_bad_scene_or_frame(tmp_path, scene, frame, message):
  source = OneSceneSource([scene_factory.straight_road_scene(num_frames=40)])
  with pytest.raises(ValueError, match=message):
    raster_image.render_scene_frame(
        source, scene, frame, small_config(), str(tmp_path / "x.png")
    )


def test_render_sample_to_png_takes_one_sample(tmp_path):
  sample = structs.Sample(
      **{f.name: np.zeros((2, 3)) for f in dataclasses.fields(structs.Sample)}
  )
  with pytest.raises(ValueError, match="one unbatched sample"):
    raster_image.render_sample_to_png(sample, PARAMS, str(tmp_path / "x.png"))


def far_agents_views(tmp_path, perturbed=False):
  """The views of frame 5 of a road with agents 7.5, 17.5, 27.5, 37.5 m ahead,
  seen with a 20 m range and a 70 deg field of view."""
  config = small_config()
  with config.unlocked():
    config.degrade.range_m = 20.0
    config.degrade.fov_deg = 70.0
  source = OneSceneSource([scene_factory.straight_road_scene(num_agents=4)])
  batch = raster_image.scene_frame_sample(source, 0, 5, config)
  views = raster_image.training_views(batch, config, perturbed=perturbed)
  params = rasterize.RasterParams.from_config(config.raster)
  out = str(tmp_path / "frame.png")
  return config, source, params, out, views


def test_degraded_view_loses_the_far_agents_and_av_grade_is_unchanged(
    tmp_path,
):
  config, source, params, out, views = far_agents_views(tmp_path)
  assert list(views) == ["av_grade", "degraded"]
  written = raster_image.render_views(views, params, out)
  compare = str(tmp_path / "frame_compare.png")
  assert written == [out, str(tmp_path / "frame_degraded.png"), compare]
  # The AV-grade picture is the one `render_scene_frame` (the AV-grade
  # command) writes, byte for byte.
  today = str(tmp_path / "today.png")
  raster_image.render_scene_frame(source, 0, 5, config, today)
  with open(out, "rb") as f, open(today, "rb") as g:
    assert f.read() == g.read()
  av_grade = np.load(raster_image.channels_path(out))
  degraded = np.load(str(tmp_path / "frame_degraded.npy"))
  agents = rasterize.channel_index(params, "agents_0")
  # Ego at column 16 (x = 0), 1 px per metre: the agents 27.5 and 37.5 m
  # ahead (from column 41) are gone, the ones within 20 m (up to column 36) stay.
  far, near = np.s_[:, 40:], np.s_[:, :40]
  assert av_grade[..., agents][far].sum() > 10
  assert degraded[..., agents][far].sum() == 0
  np.testing.assert_array_equal(
      degraded[..., agents][near], av_grade[..., agents][near]
  )
  maps = rasterize.channel_index(params, "drivable_area")
  np.testing.assert_array_equal(degraded[..., maps], av_grade[..., maps])
  side = np.asarray(Image.open(compare))
  assert side.shape == (48, 2 * 64 + raster_image.PANEL_GAP_PX, 3)


def test_av_grade_config_draws_one_picture(tmp_path):
  config = small_config()
  source = OneSceneSource([scene_factory.straight_road_scene()])
  batch = raster_image.scene_frame_sample(source, 0, 5, config)
  views = raster_image.training_views(batch, config)
  assert list(views) == ["av_grade"]
  params = rasterize.RasterParams.from_config(config.raster)
  out = str(tmp_path / "frame.png")
  assert raster_image.render_views(views, params, out) == [out]


def test_perturbed_view_moves_the_ego_frame(tmp_path):
  _, _, params, out, views = far_agents_views(tmp_path, perturbed=True)
  assert list(views) == ["av_grade", "degraded", "perturbed"]
  moved = np.asarray(views["perturbed"].ego_future_xy)
  assert not np.array_equal(moved, np.asarray(views["degraded"].ego_future_xy))
  written = raster_image.render_views(views, params, out)
  assert written[-1].endswith("frame_compare.png")
  assert np.asarray(Image.open(written[-1])).shape[1] == 3 * 64 + 8
