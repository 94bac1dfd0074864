"""`open_scene_source`: finding the zarr and the map beside it."""

import sys
import types

import numpy as np
import pytest

import avplan_jax.data
from avplan_jax.data import datasets
from avplan_jax.data import road_map as rm
from configs import base
from tests import l5_store_factory as factory


def _config():
  config = base.get_config()
  config.data.max_scene_frames = 8
  config.data.max_scene_lanes = 4
  return config


def _store(folder, name="a.zarr", frames=(5,)):
  folder.mkdir(parents=True, exist_ok=True)
  return factory.write_store(folder / name, factory.scene_records(frames))


def test_zarr_directory_or_folder_with_one_zarr(tmp_path):
  zarr_path = _store(tmp_path / "d")
  for path in (zarr_path, tmp_path / "d"):
    source = datasets.open_scene_source(path, _config())
    assert source.path == zarr_path and source.num_scenes == 1


def test_folder_with_several_or_no_zarr_lists_what_it_found(tmp_path):
  _store(tmp_path, "a.zarr")
  _store(tmp_path, "b.zarr")
  with pytest.raises(ValueError, match=r"found 2: \['a.zarr', 'b.zarr'\]"):
    datasets.open_scene_source(tmp_path, _config())
  (tmp_path / "empty").mkdir()
  (tmp_path / "empty" / "notes.txt").write_text("x")
  with pytest.raises(ValueError, match=r"found 0: \[\].*notes.txt"):
    datasets.open_scene_source(tmp_path / "empty", _config())
  with pytest.raises(FileNotFoundError, match="nowhere"):
    datasets.open_scene_source(tmp_path / "nowhere", _config())


def test_road_map_json_beside_the_zarr_is_used(tmp_path):
  _store(tmp_path)
  xs = np.array([94.0, 130.0])
  lane = rm.Lane(
      id="lane-a",
      left=np.stack([xs, [201.5] * 2], -1),
      right=np.stack([xs, [198.5] * 2], -1),
  )
  rm.save_road_map(rm.RoadMap([lane], [], []), str(tmp_path / rm.ROAD_MAP_FILE))
  source = datasets.open_scene_source(tmp_path, _config())
  assert [l.id for l in source.road_map.lanes] == ["lane-a"]
  scene = source.read_scene(0)
  assert scene.map.lane_valid[:, 0].sum() == 2  # 36 m: two 16-point chunks
  np.testing.assert_allclose(scene.map.lane_left[0, 0], [-6.0, 1.5])


def test_semantic_map_with_meta_goes_to_the_l5_map_reader(
    tmp_path, monkeypatch
):
  _store(tmp_path)
  (tmp_path / "semantic_map.pb").write_bytes(b"")
  (tmp_path / "meta.json").write_text("{}")
  calls = []
  expected = rm.RoadMap([], [rm.Crosswalk("c", np.zeros((3, 2)))], [])

  def fake_reader(pb_path, meta_path):
    calls.append((pb_path, meta_path))
    return expected

  fake = types.ModuleType("avplan_jax.data.l5_semantic_map")
  fake.read_semantic_map = fake_reader
  monkeypatch.setitem(sys.modules, "avplan_jax.data.l5_semantic_map", fake)
  monkeypatch.setattr(avplan_jax.data, "l5_semantic_map", fake, raising=False)
  source = datasets.open_scene_source(tmp_path, _config())
  assert calls == [
      (str(tmp_path / "semantic_map.pb"), str(tmp_path / "meta.json"))
  ]
  assert source.road_map is expected


def test_no_map_warns_and_uses_an_empty_map(tmp_path, caplog):
  _store(tmp_path)
  source = datasets.open_scene_source(tmp_path, _config())
  assert "using an empty map" in caplog.text
  assert source.road_map.lanes == [] and source.road_map.lights == []
  assert not source.read_scene(0).map.lane_valid.any()


def test_source_reads_scenes_stats_and_raw_records(tmp_path):
  _store(tmp_path, frames=(4, 10))
  source = datasets.open_scene_source(tmp_path, _config())
  scene = source.read_scene(1)
  assert int(scene.num_frames) == 8 and int(scene.scene_index) == 1
  stats = source.scene_stats(1)
  assert stats["frames_truncated"] == 2 and stats["agent_rows"] == 16
  raw = source.raw_scene(1)  # all stored frames, not truncated
  assert raw.num_frames == 10 and len(raw.agents) == 20
  np.testing.assert_array_equal(raw.agent_frame, np.repeat(np.arange(10), 2))
