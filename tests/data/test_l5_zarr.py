"""The L5 zarr reader on the real sample scene and on small hand-made stores.

Real-scene expectations are computed here from the raw arrays with numpy alone
(zarr's own reader, no code of `l5_zarr`), so they check the reader independently.
"""

import jax
import numpy as np
import pytest
import zarr

from avplan_jax.data import l5_zarr
from avplan_jax.data import road_map as rm
from avplan_jax.data import samples
from avplan_jax.data import structs
from tests import l5_store_factory as factory
from tests import shared_data

REAL_ZARR = shared_data.L5_SAMPLE_ZARR
needs_real_scene = shared_data.needs_l5_sample


@pytest.fixture(scope="module")
def real():
  """(raw arrays read by zarr directly, SceneLog, stats) of the real scene."""
  group = zarr.open_group(str(REAL_ZARR), mode="r")
  raw = {
      name: group[name][:]
      for name in ("scenes", "frames", "agents", "traffic_light_faces")
  }
  scene, stats = l5_zarr.L5ZarrDataset(
      REAL_ZARR, factory.read_options()
  ).read_scene(0)
  return raw, scene, stats


def _kept_rows(raw):
  """(row indices, frame of each) of agents passing the label filter, by numpy."""
  probs = raw["agents"]["label_probabilities"]
  kept = probs[:, 3:16].sum(axis=1) > 0.5
  intervals = raw["frames"]["agent_index_interval"]
  frame_of_row = np.zeros(len(probs), int)
  for f, (start, stop) in enumerate(intervals):
    frame_of_row[start:stop] = f
  rows = np.flatnonzero(kept)
  return rows, frame_of_row[rows]


@needs_real_scene
def test_real_sizes():
  dataset = l5_zarr.L5ZarrDataset(REAL_ZARR)
  assert (
      dataset.num_scenes,
      dataset.num_frames,
      dataset.num_agents,
      dataset.num_tl_faces,
  ) == (1, 248, 20802, 3216)
  assert dataset.scene_frame_range(0) == (0, 248)


@needs_real_scene
def test_real_kept_agents_per_frame(real):
  raw, scene, stats = real
  _, frames = _kept_rows(raw)
  expected = np.bincount(frames, minlength=248)
  np.testing.assert_array_equal(
      np.asarray(scene.agent_valid).sum(axis=1), expected
  )
  assert stats["agent_rows"] == 20802
  assert stats["agent_rows_kept"] == expected.sum()
  assert stats["rows_below_threshold"] == 20802 - expected.sum()
  assert int(scene.num_frames) == 248


@needs_real_scene
def test_real_every_kept_row_lands_in_its_track_slot(real):
  raw, scene, _ = real
  rows, frames = _kept_rows(raw)
  agents = raw["agents"][rows]
  track_ids = np.unique(agents["track_id"])
  np.testing.assert_array_equal(
      scene.agent_track_id[: len(track_ids)], track_ids
  )
  assert (scene.agent_track_id[len(track_ids) :] == -1).all()
  slots = np.searchsorted(track_ids, agents["track_id"])
  origin = raw["frames"]["ego_translation"][0, :2]
  np.testing.assert_allclose(
      scene.agent_xy[frames, slots], agents["centroid"] - origin, atol=1e-4
  )
  np.testing.assert_array_equal(scene.agent_yaw[frames, slots], agents["yaw"])
  np.testing.assert_array_equal(
      scene.agent_extent[frames, slots], agents["extent"][:, :2]
  )
  np.testing.assert_array_equal(
      scene.agent_label[frames, slots],
      agents["label_probabilities"].argmax(axis=1),
  )


@needs_real_scene
def test_real_ego_pose(real):
  raw, scene, _ = real
  rotation = raw["frames"]["ego_rotation"]
  translation = raw["frames"]["ego_translation"]
  np.testing.assert_allclose(
      scene.ego_yaw, np.arctan2(rotation[:, 1, 0], rotation[:, 0, 0]), atol=1e-6
  )
  np.testing.assert_array_equal(scene.origin, translation[0, :2])
  np.testing.assert_allclose(
      scene.ego_xy, translation[:, :2] - translation[0, :2], atol=1e-4
  )


SHAPE = samples.SampleShape(
    history_frames=3,
    future_frames=12,
    max_agents=8,
    max_lanes=4,
    max_crosswalks=2,
)


SAMPLE_FRAMES = (0, 100, 240)


@pytest.fixture(scope="module")
def real_samples(real):
  """Samples at SAMPLE_FRAMES of the real scene (one jit compilation)."""
  return samples.samples_at_frames(real[1], np.array(SAMPLE_FRAMES), SHAPE)


@needs_real_scene
def test_real_sample_future_targets(real, real_samples):
  raw, _, _ = real
  s = real_samples
  translation = raw["frames"]["ego_translation"][:, :2]
  rotation = raw["frames"]["ego_rotation"]
  for k, t in enumerate(SAMPLE_FRAMES):
    yaw = np.arctan2(rotation[t, 1, 0], rotation[t, 0, 0])
    to_ego = np.array([[np.cos(yaw), np.sin(yaw)], [-np.sin(yaw), np.cos(yaw)]])
    future = np.arange(t + 1, min(t + 13, 248))
    expected = (translation[future] - translation[t]) @ to_ego.T
    n = len(future)
    np.testing.assert_allclose(s.ego_future_xy[k, :n], expected, atol=2e-4)
    np.testing.assert_array_equal(s.ego_future_valid[k], np.arange(12) < n)
    assert (s.ego_future_xy[k, n:] == 0).all()


@needs_real_scene
def test_real_nearest_agent_in_ego_frame(real, real_samples):
  raw, _, _ = real
  k, t = 1, SAMPLE_FRAMES[1]
  start, stop = raw["frames"]["agent_index_interval"][t]
  agents = raw["agents"][start:stop]
  agents = agents[agents["label_probabilities"][:, 3:16].sum(axis=1) > 0.5]
  ego = raw["frames"]["ego_translation"][t, :2]
  nearest = agents[np.argmin(np.linalg.norm(agents["centroid"] - ego, axis=1))]
  rotation = raw["frames"]["ego_rotation"][t]
  yaw = np.arctan2(rotation[1, 0], rotation[0, 0])
  dx, dy = nearest["centroid"] - ego
  expected = [
      np.cos(yaw) * dx + np.sin(yaw) * dy,
      -np.sin(yaw) * dx + np.cos(yaw) * dy,
  ]

  s = real_samples
  slot = list(np.asarray(s.agent_track_id[k])).index(int(nearest["track_id"]))
  assert slot == 0  # the nearest agent comes first
  assert s.agent_valid[k, slot, 0]
  np.testing.assert_allclose(s.agent_xy[k, slot, 0], expected, atol=2e-4)


# ------------------------------------------------------------ hand-made stores


def _read(tmp_path, records, frames=8, agents=4, road_map=None):
  """Writes `records` and opens them with small padded sizes (F, A, L=2, P=4)."""
  path = factory.write_store(tmp_path / "d.zarr", records)
  options = factory.read_options(
      max_scene_frames=frames,
      max_scene_agents=agents,
      max_scene_lanes=2,
      lane_points=4,
      max_crosswalks=1,
      crosswalk_points=4,
      history_frames=2,
      future_frames=3,
  )
  return l5_zarr.L5ZarrDataset(path, options, road_map)


def test_without_options_it_reads_raw_rows_only(tmp_path):
  path = factory.write_store(tmp_path / "d.zarr", factory.scene_records())
  dataset = l5_zarr.L5ZarrDataset(path)
  assert dataset.read_raw_scene(0).num_frames == 5
  with pytest.raises(ValueError, match="without SceneReadOptions"):
    dataset.read_scene(0)


def test_scene_frame_and_padding(tmp_path):
  dataset = _read(tmp_path, factory.scene_records(frames_per_scene=(6, 3)))
  assert dataset.num_scenes == 2 and dataset.scene_frame_range(1) == (6, 9)
  scene, stats = dataset.read_scene(1)
  # Scene 1's own first ego position is its origin; agents 10 and 20 m ahead.
  np.testing.assert_array_equal(scene.origin, factory.EGO_START)
  np.testing.assert_allclose(scene.ego_xy[:3, 0], [0, 1, 2])
  np.testing.assert_allclose(scene.agent_xy[2, :2], [[12, 3], [22, 3]])
  assert int(scene.num_frames) == 3 and stats["frames"] == 3
  assert not scene.agent_valid[3:].any() and (scene.ego_xy[3:] == 0).all()
  np.testing.assert_array_equal(scene.agent_track_id, [1, 2, -1, -1])
  assert stats["short_scene"] == 1  # 3 < 2 + 1 + 3
  assert dataset.read_scene(0)[1]["short_scene"] == 0


def test_nearest_tracks_kept_and_rest_counted(tmp_path):
  dataset = _read(tmp_path, factory.scene_records(agents_per_frame=3), agents=2)
  scene, stats = dataset.read_scene(0)
  np.testing.assert_array_equal(scene.agent_track_id, [1, 2])
  assert (
      stats["tracks_kept"],
      stats["tracks_dropped"],
      stats["rows_dropped"],
  ) == (2, 1, 5)
  assert stats["agent_rows_kept"] == 10


def test_long_scene_truncated_and_counted(tmp_path):
  dataset = _read(
      tmp_path, factory.scene_records(frames_per_scene=(6,)), frames=4
  )
  scene, stats = dataset.read_scene(0)
  assert int(scene.num_frames) == 4 and scene.ego_xy.shape == (4, 2)
  assert stats["frames_truncated"] == 2 and stats["agent_rows"] == 8


def test_label_filter_sums_car_to_animal(tmp_path):
  records = factory.scene_records(frames_per_scene=(2,))
  probs = records["agents"]["label_probabilities"]
  probs[:] = 0.0
  probs[
      0, [structs.L5_LABEL_INDEX["CAR"], structs.L5_LABEL_INDEX["PEDESTRIAN"]]
  ] = (
      0.4,
      0.2,
  )  # 0.6 kept, argmax CAR with 0.4
  probs[
      1, [structs.L5_LABEL_INDEX["UNKNOWN"], structs.L5_LABEL_INDEX["CAR"]]
  ] = (
      0.5,
      0.5,
  )  # exactly 0.5: not above the threshold
  probs[2, structs.L5_LABEL_INDEX["ANIMAL"]] = 0.51
  probs[3, structs.L5_LABEL_INDEX["AVRESEARCH_DONTCARE"]] = 1.0
  scene, stats = _read(tmp_path, records).read_scene(0)
  np.testing.assert_array_equal(
      scene.agent_valid[:2, :2], [[True, False], [True, False]]
  )
  assert scene.agent_label[0, 0] == structs.L5_LABEL_INDEX["CAR"]
  np.testing.assert_allclose(scene.agent_label_prob[0, 0], 0.4)
  assert scene.agent_label[1, 0] == structs.L5_LABEL_INDEX["ANIMAL"]
  assert stats["rows_below_threshold"] == 2


def test_duplicate_track_rows_counted(tmp_path):
  records = factory.scene_records(frames_per_scene=(3,))
  records["agents"]["track_id"][1] = 1  # frame 0 now holds track 1 twice
  scene, stats = _read(tmp_path, records).read_scene(0)
  assert stats["rows_duplicate"] == 1
  np.testing.assert_allclose(
      scene.agent_xy[0, 0], [10, 3]
  )  # the first row wins
  assert scene.agent_valid[:3, 1].tolist() == [False, True, True]


def test_traffic_light_states_per_frame(tmp_path):
  xs = np.array([94.0, 106.0])  # 12 m: two 4-point chunks at 2 m spacing
  lane = rm.Lane(
      id="a",
      left=np.stack([xs, [201.5] * 2], -1),
      right=np.stack([xs, [198.5] * 2], -1),
      light_ids=("L0",),
  )
  road = rm.RoadMap(
      lanes=[lane],
      crosswalks=[],
      lights=[rm.TrafficLight("L0", {"f0": "green"})],
  )
  dataset = _read(
      tmp_path, factory.scene_records(frames_per_scene=(4,)), road_map=road
  )
  scene, stats = dataset.read_scene(0)
  green, unknown = structs.LaneLightState.GREEN, structs.LaneLightState.UNKNOWN
  # f0 is ACTIVE on even frames; padded frames 4..7 are zeros.
  np.testing.assert_array_equal(
      scene.lane_state[:, 0], [green, unknown, green, unknown, 0, 0, 0, 0]
  )
  assert scene.map.lane_state[0] == green
  np.testing.assert_array_equal(scene.lane_state[:, 1], scene.lane_state[:, 0])
  assert scene.map.lane_valid.all()
  np.testing.assert_allclose(
      scene.map.lane_left[:, 0], [[-6.0, 1.5], [0.0, 1.5]]
  )
  assert stats["tl_face_rows"] == 4 and stats["lanes_dropped"] == 0


def test_empty_map_keeps_configured_lane_points(tmp_path):
  scene, _ = _read(tmp_path, factory.scene_records()).read_scene(0)
  assert scene.map.lane_left.shape == (2, 4, 2)
  assert scene.lane_state.shape == (8, 2) and not scene.lane_state.any()


def test_one_scene_reads_only_its_own_chunks(tmp_path):
  # Agents of scene 1 live in chunk 2 and beyond; break it: scene 0 still reads.
  records = factory.scene_records(frames_per_scene=(2, 2))
  path = factory.write_store(tmp_path / "d.zarr", records, chunks={"agents": 2})
  (tmp_path / "d.zarr" / "agents" / "2").write_bytes(b"broken")
  dataset = l5_zarr.L5ZarrDataset(path, factory.read_options())
  assert dataset.read_scene(0)[1]["agent_rows"] == 4
  with pytest.raises(l5_zarr.L5FormatError, match="chunk 2"):
    dataset.read_scene(1)


def test_scene_log_is_jittable(tmp_path):
  scene, _ = _read(tmp_path, factory.scene_records()).read_scene(0)
  total = jax.jit(lambda s: s.agent_xy.sum() + s.ego_xy.sum())(scene)
  np.testing.assert_allclose(
      total,
      np.asarray(scene.agent_xy).sum() + np.asarray(scene.ego_xy).sum(),
      rtol=1e-6,
  )
