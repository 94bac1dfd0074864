"""Tests of what is derived from a generated dataset: statistics and pictures."""

import os

import numpy as np
import pytest
from PIL import Image

from avplan_jax.data import l5_format
from avplan_jax.data import structs
from avplan_jax.physics import separating_axes
from avplan_jax.plots import animation
from avplan_jax.plots import scene_animation
from avplan_jax.synthetic.traffic import boxes
from avplan_jax.synthetic.city import city_builder
from avplan_jax.synthetic.city import city_map as cm
from avplan_jax.synthetic.dataset import generate
from avplan_jax.synthetic.dataset import statistics


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
  out = str(tmp_path_factory.mktemp("syn") / "one")
  return generate.generate_dataset(
      out,
      1 / generate.SCENES_PER_HOUR,
      seed=1,
      frames_per_scene=20,
      warmup_frames=5,
      map_params=cm.MapParams(columns=5, rows=5),
      progress=False,
      workers=1,
  )


def _frames(ego_xy, counts):
  frames = np.zeros(len(ego_xy), l5_format.FRAME_DTYPE)
  frames["ego_translation"][:, :2] = ego_xy
  end = np.cumsum(counts)
  frames["agent_index_interval"] = np.stack([end - counts, end], -1)
  return frames


def _agents(xy, label):
  agents = np.zeros(len(xy), l5_format.AGENT_DTYPE)
  agents["centroid"] = xy
  agents["label_probabilities"][np.arange(len(xy)), label] = 1.0
  return agents


def test_agent_statistics_exact():
  car, ped, unknown = (
      structs.L5_LABEL_INDEX[n] for n in ("CAR", "PEDESTRIAN", "UNKNOWN")
  )
  # Frame 0 (ego at 0, 0): a car 10 m away, a pedestrian 30 m away, an unknown
  # object 5 m away. Frame 1 (ego at 100, 0): a car 50 m away.
  frames = _frames(np.array([[0.0, 0.0], [100.0, 0.0]]), np.array([3, 1]))
  agents = _agents(
      np.array([[10.0, 0], [0, 30.0], [5.0, 0], [150.0, 0]]),
      [car, ped, unknown, car],
  )
  stats = statistics.agent_statistics(frames, agents)
  assert stats["agents_per_frame_mean"] == 2.0
  assert stats["kept_agents_per_frame_mean"] == 1.5
  assert stats["fraction_rows_filtered"] == 0.25
  assert stats["fraction_kept_within_m"] == {
      "20": 1 / 3,
      "40": 2 / 3,
      "60": 1.0,
  }
  assert stats["label_mix_kept"] == {"CAR": 2 / 3, "PEDESTRIAN": 1 / 3}
  assert stats["max_distance_m"] == 50.0


def test_speed_and_event_statistics_exact():
  speed = np.array([0.0, 0.1, 1.0, 6.0, 12.0])
  stats = statistics.speed_statistics(speed)
  assert stats["ego_fraction_standing"] == 0.4
  assert stats["ego_speed_mean"] == pytest.approx(19.1 / 5)
  assert stats["ego_speed_histogram"]["0-0.3"] == 0.4
  assert stats["ego_speed_histogram"]["11-14"] == 0.2
  events = [
      {
          "brake_for_leader": 2,
          "stop_at_light": 0,
          "stop_at_stop_sign": 1,
          "yield_at_junction": 0,
          "yield_to_pedestrian": 1,
          "frames_by_reason": {"free": 1.0},
      },
      {
          "brake_for_leader": 1,
          "stop_at_light": 1,
          "stop_at_stop_sign": 0,
          "yield_at_junction": 0,
          "yield_to_pedestrian": 0,
          "frames_by_reason": {"free": 0.5},
      },
  ]
  out = statistics.event_statistics(events, hours=0.5)
  assert out["brake_for_leader"] == {"per_hour": 6.0, "fraction_of_scenes": 1.0}
  assert out["stop_at_light"] == {"per_hour": 2.0, "fraction_of_scenes": 0.5}
  assert out["frames_by_reason"] == {"free": 0.75}


def test_dataset_statistics_of_a_generated_dataset(dataset):
  stats = statistics.dataset_statistics(dataset)
  assert stats["scenes"] == 1 and stats["frames"] == 20
  assert stats["hours"] == pytest.approx(20 / 36_000)
  assert stats["agents_per_frame_mean"] > 10
  assert 0.0 < stats["fraction_rows_filtered"] < 0.5
  assert stats["max_distance_m"] <= 150.5  # the perception range (+ jitter)
  assert set(stats["expert_events"]) >= set(statistics.EVENT_NAMES)
  with pytest.raises(FileNotFoundError, match="scenes.zarr"):
    statistics.dataset_statistics(os.path.dirname(dataset))


def test_box_overlap_exact():
  def overlaps_box_at_origin(x, y, yaw=0.0, size=(4.0, 2.0)):
    # Whether a box at (x, y, yaw) overlaps a 4 x 2 box at the origin.
    return separating_axes.boxes_overlap(
        np.zeros(3),
        np.array([4.0, 2.0]),
        np.array([x, y, yaw]),
        np.array(size),
        xp=np,
    )

  assert overlaps_box_at_origin(3.9, 0.0)  # 0.1 m overlap
  assert not overlaps_box_at_origin(4.1, 0.0)  # 0.1 m apart
  assert not overlaps_box_at_origin(0.0, 2.5)  # side by side
  # A 2 x 2 box turned by 45 degrees has its corners sqrt(2) from its centre:
  # centred at x = 2 + sqrt(2) - 0.2 its left corner is 0.2 m inside the first
  # box (whose right edge is x = 2); 0.2 m further right it is clear.
  diamond = (np.pi / 4, (2.0, 2.0))
  assert overlaps_box_at_origin(2.0 + np.sqrt(2.0) - 0.2, 0.0, *diamond)
  assert not overlaps_box_at_origin(2.0 + np.sqrt(2.0) + 0.2, 0.0, *diamond)
  pairs = boxes.overlapping_pairs(
      np.array([[0.0, 0.0], [3.9, 0.0], [20.0, 0]]),
      np.zeros(3),
      np.full(3, 4.0),
      np.full(3, 2.0),
  )
  np.testing.assert_array_equal(pairs, [[0, 1]])


def test_render_png_gif_and_frames(dataset, tmp_path):
  view = scene_animation.load_scene(dataset, 0)
  assert len(view.frames) == 20 and len(view.agents) == 20
  png = str(tmp_path / "f.png")
  animation.save(view, png, frame=5, size_px=120)
  image = Image.open(png)
  assert image.size == (120, 120)
  pixels = np.asarray(image.convert("RGB")).reshape(-1, 3)
  # The ego (red) and the road (grey) are drawn.
  assert (
      (pixels[:, 0] > 150) & (pixels[:, 1] < 80) & (pixels[:, 2] < 80)
  ).any()
  assert (np.abs(pixels - 217).max(axis=1) < 3).any()
  gif = str(tmp_path / "a.gif")
  animation.save(view, gif, every=10, size_px=100)
  assert Image.open(gif).n_frames == 2
  written = animation.save(view, str(tmp_path / "frames"), every=10, size_px=80)
  assert [os.path.basename(p) for p in written] == [
      "frame_0000.png",
      "frame_0010.png",
  ]
  with pytest.raises(ValueError, match="scene 3 out of range"):
    scene_animation.load_scene(dataset, 3)


def test_render_shows_the_buildings_of_a_synthetic_city(dataset, tmp_path):
  city = city_builder.generate_city_map(
      generate.map_seed(1), cm.MapParams(columns=5, rows=5)
  )
  view = scene_animation.load_scene(dataset, 0)
  np.testing.assert_array_equal(view.buildings, city.building_corners)
  png = str(tmp_path / "b.png")
  animation.save(view, png, frame=0, radius_m=120.0, size_px=160)
  pixels = np.asarray(Image.open(png).convert("RGB")).reshape(-1, 3)
  wall = np.array([0xE8, 0xE1, 0xD4])  # the building fill
  assert (np.abs(pixels - wall).max(axis=1) < 3).any()
  # Data without a city seed (e.g. real L5 data) has none.
  assert scene_animation.synthetic_buildings(str(tmp_path)).shape == (0, 4, 2)
