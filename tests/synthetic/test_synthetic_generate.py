"""Tests of the synthetic dataset generator: layout, determinism, resumption."""

import json
import os

import numpy as np
import pytest
import zarr

from avplan_jax.data import datasets
from avplan_jax.data import l5_format
from avplan_jax.data import road_map as rm
from avplan_jax.synthetic.city import city_map as cm
from avplan_jax.synthetic.dataset import generate
from configs import base

_SMALL_MAP = cm.MapParams(columns=5, rows=5)
_TINY = dict(
    frames_per_scene=30,
    warmup_frames=10,
    map_params=_SMALL_MAP,
    progress=False,
    workers=1,
)
_TWO_SCENES_H = 2 / generate.SCENES_PER_HOUR


def _chunk_bytes(zarr_path):
  """{relative path: bytes} of every file of a zarr directory."""
  found = {}
  for root, _, files in os.walk(zarr_path):
    for name in files:
      path = os.path.join(root, name)
      with open(path, "rb") as f:
        found[os.path.relpath(path, zarr_path)] = f.read()
  return found


@pytest.fixture(scope="module")
def two_scene_dataset(tmp_path_factory):
  out = str(tmp_path_factory.mktemp("syn") / "two")
  return generate.generate_dataset(
      out, _TWO_SCENES_H, seed=3, block_scenes=2, **_TINY
  )


def test_scenes_for_hours():
  assert generate.scenes_for_hours(1.0) == 144
  assert generate.scenes_for_hours(0.1) == 15  # ceil(14.4)
  assert generate.scenes_for_hours(_TWO_SCENES_H) == 2
  with pytest.raises(ValueError, match="hours"):
    generate.scenes_for_hours(0.0)


def test_blocks_even_and_a_multiple_of_the_workers():
  # 144 scenes in blocks of at most 16: 9 blocks, evened out to 10 for two
  # processes, of 14 or 15 scenes, covering the scenes in order.
  blocks = generate.scene_blocks(0, 144, 16, 2)
  assert [len(b) for b in blocks] == [14, 14, 15, 14, 15, 14, 14, 15, 14, 15]
  np.testing.assert_array_equal(np.concatenate(blocks), np.arange(144))
  # Resuming at scene 5 of 20: two blocks.
  blocks = generate.scene_blocks(5, 20, 16, 2)
  np.testing.assert_array_equal(blocks[0], np.arange(5, 12))
  np.testing.assert_array_equal(blocks[1], np.arange(12, 20))
  assert [len(b) for b in generate.scene_blocks(0, 3, 16, 4)] == [1, 1, 1]
  assert generate.scene_blocks(7, 7, 16, 2) == []


def test_layout_and_dtypes(two_scene_dataset):
  names = sorted(os.listdir(two_scene_dataset))
  assert names == sorted(
      [
          generate.ZARR_NAME,
          rm.ROAD_MAP_FILE,
          generate.INFO_FILE,
          generate.EVENTS_FILE,
      ]
  )
  group = zarr.open_group(
      os.path.join(two_scene_dataset, generate.ZARR_NAME), mode="r"
  )
  for name, dtype in l5_format.ARRAY_DTYPES.items():
    assert group[name].dtype == dtype, name
  scenes, frames = group["scenes"][:], group["frames"][:]
  agents, faces = group["agents"][:], group["traffic_light_faces"][:]
  assert len(scenes) == 2 and len(frames) == 60
  np.testing.assert_array_equal(
      scenes["frame_index_interval"], [[0, 30], [30, 60]]
  )
  # Intervals are contiguous and cover every row.
  agent_iv = frames["agent_index_interval"]
  assert agent_iv[0, 0] == 0 and agent_iv[-1, 1] == len(agents)
  np.testing.assert_array_equal(agent_iv[1:, 0], agent_iv[:-1, 1])
  face_iv = frames["traffic_light_faces_index_interval"]
  assert face_iv[-1, 1] == len(faces)
  np.testing.assert_array_equal(face_iv[1:, 0], face_iv[:-1, 1])
  # 10 Hz timestamps; ego pose is (x, y, 0) with a yaw rotation about z.
  np.testing.assert_array_equal(
      np.diff(frames["timestamp"][:30]), l5_format.TIMESTAMP_STEP_NS
  )
  assert (frames["ego_translation"][:, 2] == 0).all()
  rotation = frames["ego_rotation"]
  np.testing.assert_allclose(rotation[:, 2], [[0, 0, 1]] * 60)
  np.testing.assert_allclose(rotation[:, 0, 0], rotation[:, 1, 1])
  np.testing.assert_allclose(rotation[:, 0, 1], -rotation[:, 1, 0])
  np.testing.assert_allclose(np.linalg.det(rotation), 1.0)
  # Label beliefs are distributions; every face id is one of the map's faces.
  np.testing.assert_allclose(
      agents["label_probabilities"].sum(1), 1.0, atol=1e-5
  )
  road = rm.load_road_map(os.path.join(two_scene_dataset, rm.ROAD_MAP_FILE))
  map_faces = {f for light in road.lights for f in light.face_colours}
  assert set(faces["face_id"]) <= map_faces
  # Exactly one lit face per reported light and frame.
  active = faces["traffic_light_face_status"][:, l5_format.FACE_ACTIVE]
  assert active.sum() * 3 == len(faces)


def test_track_ids_unique_per_frame_and_from_one(two_scene_dataset):
  group = zarr.open_group(
      os.path.join(two_scene_dataset, generate.ZARR_NAME), mode="r"
  )
  frames, agents = group["frames"][:], group["agents"][:]
  for start, end in frames["agent_index_interval"]:
    ids = agents["track_id"][start:end]
    assert len(np.unique(ids)) == len(ids)
  first_scene = agents["track_id"][: frames["agent_index_interval"][29, 1]]
  assert first_scene.min() == 1
  assert len(np.unique(first_scene)) == first_scene.max()  # 1..n, no holes


def test_reads_back_through_the_project_reader(two_scene_dataset):
  source = datasets.open_scene_source(two_scene_dataset, base.get_config())
  assert source.num_scenes == 2
  log = source.read_scene(1)
  assert int(log.num_frames) == 30
  assert log.agent_valid.any()
  assert log.map.lane_valid.any()
  stats = source.scene_stats(1)
  assert stats["timestamp_gaps"] == 0 and stats["rows_nonfinite"] == 0


def test_same_seed_same_bytes_whatever_the_block_size(
    two_scene_dataset, tmp_path
):
  again = generate.generate_dataset(
      str(tmp_path / "again"), _TWO_SCENES_H, seed=3, block_scenes=1, **_TINY
  )
  first = _chunk_bytes(os.path.join(two_scene_dataset, generate.ZARR_NAME))
  second = _chunk_bytes(os.path.join(again, generate.ZARR_NAME))
  assert first.keys() == second.keys()
  assert all(first[k] == second[k] for k in first)


def test_other_seed_other_city_and_data(two_scene_dataset, tmp_path):
  other = generate.generate_dataset(
      str(tmp_path / "other"), _TWO_SCENES_H, seed=4, block_scenes=2, **_TINY
  )
  assert generate.map_seed(3) != generate.map_seed(4)
  a = zarr.open_group(os.path.join(two_scene_dataset, generate.ZARR_NAME), "r")
  b = zarr.open_group(os.path.join(other, generate.ZARR_NAME), "r")
  assert not np.array_equal(
      a["frames"]["ego_translation"][:5], b["frames"]["ego_translation"][:5]
  )


def test_interrupted_run_resumes_to_the_same_bytes(
    two_scene_dataset, tmp_path, monkeypatch
):
  out = str(tmp_path / "resumed")
  _interrupt_after_first_block(out, monkeypatch)
  assert not os.path.exists(out)  # nothing half-written in place
  with open(os.path.join(out + ".partial", "progress.json")) as f:
    assert json.load(f)["blocks_done"] == 1
  generate.generate_dataset(out, _TWO_SCENES_H, seed=3, block_scenes=1, **_TINY)
  assert not os.path.exists(out + ".partial")
  first = _chunk_bytes(os.path.join(two_scene_dataset, generate.ZARR_NAME))
  resumed = _chunk_bytes(os.path.join(out, generate.ZARR_NAME))
  assert first.keys() == resumed.keys()
  assert all(first[k] == resumed[k] for k in first)


def _file_bytes(path):
  with open(path, "rb") as f:
    return f.read()


def test_same_bytes_whatever_the_number_of_workers(two_scene_dataset, tmp_path):
  # Two blocks: this process simulates one, a worker process the other.
  tiny = dict(_TINY, workers=2)
  again = generate.generate_dataset(
      str(tmp_path / "two_workers"),
      _TWO_SCENES_H,
      seed=3,
      block_scenes=1,
      **tiny,
  )
  first = _chunk_bytes(os.path.join(two_scene_dataset, generate.ZARR_NAME))
  second = _chunk_bytes(os.path.join(again, generate.ZARR_NAME))
  assert first.keys() == second.keys()
  assert all(first[k] == second[k] for k in first)
  assert _file_bytes(os.path.join(again, generate.EVENTS_FILE)) == _file_bytes(
      os.path.join(two_scene_dataset, generate.EVENTS_FILE)
  )


def test_workers_fork_only_while_jax_runs_no_threads(monkeypatch):
  monkeypatch.setattr(generate, "_jax_may_run_threads", lambda: True)
  assert generate.worker_context().get_start_method() == "spawn"
  monkeypatch.setattr(generate, "_jax_may_run_threads", lambda: False)
  assert generate.worker_context().get_start_method() == "fork"


def _interrupt_after_first_block(out, monkeypatch):
  """Runs the two-scene dataset into `out` until its second block fails."""
  real_block = generate.simulate_block
  calls = []

  def crash_on_second_block(*args, **kwargs):
    calls.append(1)
    if len(calls) == 2:
      raise KeyboardInterrupt("simulated interruption")
    return real_block(*args, **kwargs)

  monkeypatch.setattr(generate, "simulate_block", crash_on_second_block)
  with pytest.raises(KeyboardInterrupt):
    generate.generate_dataset(
        out, _TWO_SCENES_H, seed=3, block_scenes=1, **_TINY
    )
  monkeypatch.setattr(generate, "simulate_block", real_block)
  return os.path.join(out + ".partial", "events.jsonl")


def test_resume_drops_events_of_a_block_not_recorded(
    two_scene_dataset, tmp_path, monkeypatch
):
  out = str(tmp_path / "resumed")
  events = _interrupt_after_first_block(out, monkeypatch)
  # As if the run had stopped after writing a block's events but before
  # recording its progress: the resumed run writes that block again.
  with open(events, "a") as f:
    f.write('{"from": "an unrecorded block"}\n')
  generate.generate_dataset(out, _TWO_SCENES_H, seed=3, block_scenes=1, **_TINY)
  assert _file_bytes(os.path.join(out, generate.EVENTS_FILE)) == _file_bytes(
      os.path.join(two_scene_dataset, generate.EVENTS_FILE)
  )


def test_resume_refuses_missing_events(tmp_path, monkeypatch):
  out = str(tmp_path / "resumed")
  events = _interrupt_after_first_block(out, monkeypatch)
  open(events, "w").close()
  with pytest.raises(ValueError, match="events.jsonl: events of 0 scenes"):
    generate.generate_dataset(
        out, _TWO_SCENES_H, seed=3, block_scenes=1, **_TINY
    )


def test_existing_dataset_with_other_settings_is_refused(two_scene_dataset):
  with pytest.raises(ValueError, match="other settings"):
    generate.generate_dataset(two_scene_dataset, _TWO_SCENES_H, seed=5, **_TINY)
  # Same settings: found complete, returned as is.
  assert (
      generate.generate_dataset(
          two_scene_dataset, _TWO_SCENES_H, seed=3, **_TINY
      )
      == two_scene_dataset
  )


def test_a_world_of_an_older_generator_is_refused_naming_what_to_do():
  found = {"generator_version": "4", "seed": 0, "hours": 0.2}
  asked = {"generator_version": "5", "seed": 0, "hours": 0.2, "id_churn": {}}
  message = generate.settings_mismatch(
      "/data/synthetic/train/synthetic.json", found, asked
  )
  assert "generator version 4; this code writes version 5" in message
  # Only the differing keys, each with both values, and the way out.
  assert "generator_version '4' here, '5' asked" in message
  assert "id_churn '(absent)' here, {} asked" in message
  assert "hours" not in message and "seed" not in message
  assert "Remove /data/synthetic/train" in message and "data.root" in message


# What seed 3 makes (the two tiny scenes of `two_scene_dataset`), as the
# float64 sum of |value| per numeric field of each zarr array. Pinned because a
# change of the world would give a later sitting of the study (which generates
# its data afresh on a new machine) other data than the rows already
# published, with nothing in any config to show it. A deliberate change of the
# world updates these numbers and says so. Sums at rtol 1e-9, not bytes: the
# world is meant to be the same, not a numpy build's last bit of a sine.
# Changed once on purpose for the second edition (generator version 5): track
# ids churn as in the real L5 scene (`perception.IdChurn`); agents.track_id
# went from 4961 to 11906, every other sum is the first edition's.
WORLD_FINGERPRINT = {
    "agents.rows": 671.0,
    "agents.centroid": 274165.8901804767,
    "agents.extent": 5616.9205031991005,
    "agents.yaw": 1114.407078385353,
    "agents.velocity": 2866.9948257999495,
    "agents.track_id": 11906.0,
    "agents.label_probabilities": 670.9999998807907,
    "frames.rows": 60.0,
    "frames.timestamp": 9.6000001887e19,
    "frames.agent_index_interval": 32711.0,
    "frames.traffic_light_faces_index_interval": 0.0,
    "frames.ego_translation": 24993.4950828422,
    "frames.ego_rotation": 181.59334455896027,
    "scenes.rows": 2.0,
    "scenes.frame_index_interval": 120.0,
    "scenes.start_time": 3.20000006e18,
    "scenes.end_time": 3.200000066e18,
    "traffic_light_faces.rows": 0.0,
    "traffic_light_faces.traffic_light_face_status": 0.0,
}


def test_the_world_is_the_one_the_published_rows_were_made_in(
    two_scene_dataset,
):
  root = zarr.open(
      os.path.join(two_scene_dataset, generate.ZARR_NAME), mode="r"
  )
  found = {}
  for name in sorted(root.array_keys()):
    table = root[name][...]
    found[f"{name}.rows"] = float(table.shape[0])
    for field in table.dtype.names:
      if table[field].dtype.kind in "fiu":
        values = np.abs(table[field].astype(np.float64))
        found[f"{name}.{field}"] = float(values.sum())
  assert sorted(found) == sorted(WORLD_FINGERPRINT)
  for key, expected in WORLD_FINGERPRINT.items():
    np.testing.assert_allclose(found[key], expected, rtol=1e-9, err_msg=key)
