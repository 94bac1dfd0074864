"""Sample and scene record datasets: exact round trips, keying, reuse, atomicity."""

import importlib.util
import os

import jax
import numpy as np
import pytest

from avplan_jax.data import datasets
from avplan_jax.data import loader
from avplan_jax.data import record_examples
from avplan_jax.data import samples
from avplan_jax.data import structs
from avplan_jax.data import tfds_builders
from avplan_jax.testing import scene_factory
from tests import scene_records
from tests import shared_data

NUM_FRAMES = scene_records.NUM_FRAMES
REAL_ZARR = shared_data.L5_SAMPLE_ZARR


def _shape(data_config):
  return samples.SampleShape.from_config(data_config)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
  """(data_dir, sample builder dir, scene builder dir) of the three test scenes."""
  data_dir = str(tmp_path_factory.mktemp("records"))
  config = scene_records.data_config()
  sample_dir = tfds_builders.build_sample_records(
      scene_records.ListSource(scene_records.straight_scenes()),
      config,
      data_dir,
  )
  scene_dir = tfds_builders.build_scene_records(
      scene_records.ListSource(scene_records.straight_scenes()),
      config,
      data_dir,
  )
  return data_dir, sample_dir, scene_dir


def test_samples_decode_to_exactly_what_the_sample_builder_cut(built):
  _, sample_dir, _ = built
  records = tfds_builders.open_samples(sample_dir)
  assert len(records) == sum(NUM_FRAMES)
  assert records.metadata["num_samples"] == sum(NUM_FRAMES)
  start = 0
  for scene, frames in zip(scene_records.straight_scenes(), NUM_FRAMES):
    # All 48 padded frames (the builder's compiled shape), then the real ones.
    want = jax.device_get(
        samples.samples_at_frames(
            scene, np.arange(48), _shape(scene_records.data_config())
        )
    )
    want = jax.tree.map(lambda x, n=frames: x[:n], want)
    got = records.read_batch(np.arange(start, start + frames))
    assert isinstance(got, structs.Sample)
    scene_records.assert_same_tree(got, want)
    start += frames
  # Single-record access: scene 1 (index 40 onwards), frame 5.
  one = records[45]
  assert one.scene_index == 11 and one.frame_index == 5
  assert one.agent_xy.shape == (4, 4, 2) and one.agent_xy.dtype == np.float32


def test_scenes_decode_to_exactly_the_source_scenes(built):
  _, _, scene_dir = built
  records = tfds_builders.open_scenes(scene_dir)
  assert len(records) == 3
  for i, scene in enumerate(scene_records.straight_scenes()):
    scene_records.assert_same_tree(records[i], scene)
  batch = records.read_batch([2, 0])
  np.testing.assert_array_equal(batch.num_frames, [33, 40])
  assert batch.agent_xy.shape == (2, 48, 3, 2)


def test_opening_the_wrong_record_kind_is_a_clear_error(built):
  _, sample_dir, scene_dir = built
  with pytest.raises(ValueError, match="holds 'samples' records, not 'scenes'"):
    tfds_builders.open_scenes(sample_dir)
  with pytest.raises(ValueError, match="holds 'scenes' records, not 'samples'"):
    tfds_builders.open_samples(scene_dir)


def test_float64_origin_is_kept_exactly(tmp_path):
  scene = scene_records.straight_scenes()[0].replace(
      origin=np.array([683_412.123456789, -2_109.5])
  )
  scene_dir = tfds_builders.build_scene_records(
      scene_records.ListSource([scene], fingerprint="origin"),
      scene_records.data_config(),
      str(tmp_path),
  )
  origin = tfds_builders.open_scenes(scene_dir)[0].origin
  assert origin.dtype == np.float64
  np.testing.assert_array_equal(origin, [683_412.123456789, -2_109.5])


def test_existing_build_is_reused_without_reading_scenes(built):
  data_dir, sample_dir, scene_dir = built
  files = sorted(os.listdir(sample_dir))
  mtimes = [os.path.getmtime(os.path.join(sample_dir, f)) for f in files]
  source = scene_records.ListSource(scene_records.straight_scenes())
  assert (
      tfds_builders.build_sample_records(
          source, scene_records.data_config(), data_dir
      )
      == sample_dir
  )
  assert (
      tfds_builders.build_scene_records(
          source, scene_records.data_config(), data_dir
      )
      == scene_dir
  )
  assert source.reads == 0
  assert sorted(os.listdir(sample_dir)) == files
  assert [
      os.path.getmtime(os.path.join(sample_dir, f)) for f in files
  ] == mtimes


def _sample_dir_name(source, config):
  settings = tfds_builders.SampleRecordSettings.from_config(config)
  return tfds_builders.key_name(
      tfds_builders.record_key("samples", source, settings)
  )


def _scene_dir_name(source, config):
  settings = tfds_builders.SceneRecordSettings.from_config(config)
  return tfds_builders.key_name(
      tfds_builders.record_key("scenes", source, settings)
  )


def test_every_record_changing_field_changes_the_key():
  source = scene_records.ListSource(scene_records.straight_scenes())
  reference = _sample_dir_name(source, scene_records.data_config())
  assert reference == _sample_dir_name(
      scene_records.ListSource(scene_records.straight_scenes()),
      scene_records.data_config(),
  )
  assert len(reference) == tfds_builders.KEY_HASH_LENGTH
  changes = [
      dict(history_frames=4),
      dict(future_frames=10),
      dict(max_agents=5),
      dict(max_lanes=3),
      dict(max_crosswalks=3),
      dict(max_scene_agents=4),
      dict(max_scene_lanes=5),
      dict(lane_points=8),
      dict(crosswalk_points=4),
      dict(max_scene_frames=50),
      dict(label_threshold=0.6),
      dict(frame_stride=2),
      dict(skip_incomplete_future=True),
  ]
  names = {
      _sample_dir_name(source, scene_records.data_config(**c)) for c in changes
  }
  assert reference not in names and len(names) == len(changes)
  other_source = scene_records.ListSource(
      scene_records.straight_scenes(), fingerprint="v2"
  )
  assert (
      _sample_dir_name(other_source, scene_records.data_config()) != reference
  )
  moved = scene_records.ListSource(
      scene_records.straight_scenes(), path="memory://elsewhere"
  )
  assert _sample_dir_name(moved, scene_records.data_config()) != reference
  # Fields that only shape samples leave the scene records alone.
  scene_name = _scene_dir_name(source, scene_records.data_config())
  assert (
      _scene_dir_name(
          source,
          scene_records.data_config(
              max_agents=5,
              max_lanes=3,
              frame_stride=2,
              skip_incomplete_future=True,
          ),
      )
      == scene_name
  )
  assert (
      _scene_dir_name(source, scene_records.data_config(max_scene_agents=4))
      != scene_name
  )
  assert scene_name != _sample_dir_name(source, scene_records.data_config())


def test_changed_config_builds_into_another_dir(built):
  data_dir, sample_dir, _ = built
  config = scene_records.data_config(frame_stride=5)
  other = tfds_builders.build_sample_records(
      scene_records.ListSource(scene_records.straight_scenes()),
      config,
      data_dir,
  )
  assert other != sample_dir
  records = tfds_builders.open_samples(other)
  # Every 5th frame of scenes of 40, 41 and 33 frames.
  np.testing.assert_array_equal(
      records.read_batch(range(len(records))).frame_index,
      [0, 5, 10, 15, 20, 25, 30, 35] * 2 + [40, 0, 5, 10, 15, 20, 25, 30],
  )
  assert len(tfds_builders.open_samples(sample_dir)) == sum(NUM_FRAMES)


def test_frame_samples_stride_and_incomplete_future_filter():
  scene = scene_records.straight_scenes()[0]  # 40 real frames of 48
  settings = tfds_builders.SampleRecordSettings.from_config(
      scene_records.data_config(frame_stride=5, skip_incomplete_future=True)
  )
  cut, skipped = record_examples.frame_samples(scene, settings)
  # T = 12 future frames exist for f + 12 <= 39, i.e. f <= 27.
  np.testing.assert_array_equal(cut.frame_index, [0, 5, 10, 15, 20, 25])
  assert skipped == 2  # frames 30 and 35
  assert cut.ego_future_valid.all()
  settings = tfds_builders.SampleRecordSettings.from_config(
      scene_records.data_config(frame_stride=5)
  )
  cut, skipped = record_examples.frame_samples(scene, settings)
  np.testing.assert_array_equal(cut.frame_index, np.arange(0, 40, 5))
  assert skipped == 0


def test_skip_count_is_stored_in_metadata(tmp_path):
  config = scene_records.data_config(
      frame_stride=5, skip_incomplete_future=True
  )
  sample_dir = tfds_builders.build_sample_records(
      scene_records.ListSource(scene_records.straight_scenes()),
      config,
      str(tmp_path),
  )
  records = tfds_builders.open_samples(sample_dir)
  # Complete futures: f <= 27 (40 frames), f <= 28 (41), f <= 20 (33 frames).
  np.testing.assert_array_equal(
      records.read_batch(range(len(records))).frame_index,
      [0, 5, 10, 15, 20, 25] * 2 + [0, 5, 10, 15, 20],
  )
  # Skipped: 30, 35 / 30, 35, 40 / 25, 30.
  assert records.metadata["skipped_incomplete_future"] == 7


def test_a_build_prints_one_clean_bar_and_no_download_lines(tmp_path, capfd):
  tfds_builders.build_scene_records(
      scene_records.ListSource(scene_records.straight_scenes()),
      scene_records.data_config(),
      str(tmp_path),
  )
  out, err = capfd.readouterr()
  assert out == ""  # tfds' "Downloading and preparing ... Unknown size"
  assert "scenes records" in err and "100%" in err  # the build's own bar
  assert "\x1b[" not in err  # no cursor moves of nested bars
  assert "incomplete." not in err and "Shuffling" not in err  # tfds' bars
  # The setting is tfds-wide; a build turns its bars back on afterwards.
  from tensorflow_datasets.core.utils import tqdm_utils

  assert tqdm_utils._active  # pylint: disable=protected-access


def test_records_beyond_tfds_default_buffer_build_without_tensorflow(
    built, tmp_path, monkeypatch
):
  # tfds spills a split beyond its in-memory buffer through tf.io.gfile, and
  # TensorFlow is not installed: the second edition's 10 h cells stopped
  # there. With tfds' buffer at 1 kB the test scenes are beyond it; the build
  # raises the buffer for its duration and writes the same records in the
  # same order.
  from tensorflow_datasets.core import shuffle

  monkeypatch.setattr(shuffle, "MAX_MEM_BUFFER_SIZE", 1024)
  sample_dir = tfds_builders.build_sample_records(
      scene_records.ListSource(scene_records.straight_scenes()),
      scene_records.data_config(),
      str(tmp_path),
  )
  assert shuffle.MAX_MEM_BUFFER_SIZE == 1024  # tfds' setting is restored
  got, want = (tfds_builders.open_samples(d) for d in (sample_dir, built[1]))
  assert len(got) == len(want) > 0
  for a, b in zip(
      jax.tree.leaves(got.read_batch(range(len(got)))),
      jax.tree.leaves(want.read_batch(range(len(want)))),
  ):
    np.testing.assert_array_equal(a, b)


def test_records_beyond_the_memory_buffer_are_a_clear_error(
    tmp_path, monkeypatch
):
  if importlib.util.find_spec("tensorflow") is not None:
    pytest.skip("TensorFlow is installed: tfds spills to disk through it")
  from tensorflow_datasets.core import shuffle

  monkeypatch.setattr(shuffle, "MAX_MEM_BUFFER_SIZE", 1024)
  monkeypatch.setattr(tfds_builders, "shuffle_buffer_bytes", lambda: 1024)
  with pytest.raises(OSError, match="exceed the in-memory shuffle buffer"):
    tfds_builders.build_sample_records(
        scene_records.ListSource(scene_records.straight_scenes()),
        scene_records.data_config(),
        str(tmp_path),
    )


def test_a_failed_build_still_raises(tmp_path):
  with pytest.raises(RuntimeError, match="simulated crash"):
    tfds_builders.build_scene_records(
        scene_records.ListSource(scene_records.straight_scenes(), fail_after=1),
        scene_records.data_config(),
        str(tmp_path),
    )
  from tensorflow_datasets.core.utils import tqdm_utils

  assert tqdm_utils._active  # pylint: disable=protected-access


def test_interrupted_build_leaves_nothing_complete_and_rerun_completes(
    tmp_path,
):
  data_dir = str(tmp_path)
  crashing = scene_records.ListSource(
      scene_records.straight_scenes(), fail_after=2
  )
  with pytest.raises(RuntimeError, match="simulated crash"):
    tfds_builders.build_sample_records(
        crashing, scene_records.data_config(), data_dir
    )
  assert crashing.reads == 2  # examples of two scenes were written first
  for _, _, files in os.walk(data_dir):
    assert "dataset_info.json" not in files
  name = _sample_dir_name(crashing, scene_records.data_config())
  builder_dir = os.path.join(data_dir, "sample_records", name, "1.0.0")
  assert not os.path.exists(builder_dir)
  with pytest.raises(FileNotFoundError, match="not a complete record dataset"):
    tfds_builders.open_samples(builder_dir)
  # A hard kill would leave tfds' temporary folder behind; it must not matter.
  leftover = os.path.join(
      data_dir, "sample_records", name, "incomplete.KILLED_1.0.0"
  )
  os.makedirs(leftover)
  with open(
      os.path.join(leftover, "sample_records-full.array_record-00000-of-00001"),
      "wb",
  ) as f:
    f.write(b"partial")
  assert (
      tfds_builders.build_sample_records(
          scene_records.ListSource(scene_records.straight_scenes()),
          scene_records.data_config(),
          data_dir,
      )
      == builder_dir
  )
  assert len(tfds_builders.open_samples(builder_dir)) == sum(NUM_FRAMES)


def test_scene_not_padded_to_config_is_a_clear_error(tmp_path):
  unpadded = scene_factory.straight_road_scene(num_frames=40)  # 40, not 48
  with pytest.raises(
      ValueError,
      match=r"scene 0 of memory://straight: field "
      r"ego_xy is float32\[40, 2\].*expect float32\[48, 2\]",
  ):
    tfds_builders.build_scene_records(
        scene_records.ListSource([unpadded]),
        scene_records.data_config(),
        str(tmp_path),
    )


def test_path_digest_tracks_metadata_and_chunk_sizes(tmp_path):
  store = tmp_path / "train.zarr"
  (store / "frames").mkdir(parents=True)
  (store / ".zgroup").write_text('{"zarr_format": 2}')
  (store / "frames" / ".zarray").write_text('{"shape": [248]}')
  (store / "frames" / "0").write_bytes(b"x" * 100)
  digest = tfds_builders.path_digest(str(store))
  os.utime(store / "frames" / "0", (1, 1))  # touching does not change content
  assert tfds_builders.path_digest(str(store)) == digest
  (store / "frames" / "0").write_bytes(b"y" * 101)  # re-written chunk
  resized = tfds_builders.path_digest(str(store))
  assert resized != digest
  (store / "frames" / ".zarray").write_text('{"shape": [249]}')
  assert tfds_builders.path_digest(str(store)) not in (digest, resized)
  with pytest.raises(FileNotFoundError, match="missing.zarr"):
    tfds_builders.path_digest(str(tmp_path / "missing.zarr"))


def test_source_fingerprint_uses_files_and_road_map(tmp_path):
  store = tmp_path / "val.zarr"
  store.mkdir()
  (store / ".zgroup").write_text('{"zarr_format": 2}')
  source = scene_records.ListSource(
      scene_records.straight_scenes(), path=str(store), fingerprint=None
  )
  source.road_map = {"lanes": [np.array([[0.0, 1.0]])]}
  first = tfds_builders.source_fingerprint(source)
  assert first["content"] == tfds_builders.path_digest(str(store))
  source.road_map = {"lanes": [np.array([[0.0, 1.5]])]}
  assert (
      tfds_builders.source_fingerprint(source)["road_map"] != first["road_map"]
  )


def test_value_digest_is_by_content():
  scene_a, scene_b = (
      scene_records.straight_scenes()[0],
      scene_records.straight_scenes()[0],
  )
  assert tfds_builders.value_digest(scene_a) == tfds_builders.value_digest(
      scene_b
  )
  moved = scene_a.replace(ego_xy=scene_a.ego_xy + 1e-3)
  assert tfds_builders.value_digest(moved) != tfds_builders.value_digest(
      scene_a
  )
  assert tfds_builders.value_digest([1, 2]) != tfds_builders.value_digest([12])


def test_loader_over_sample_records_gives_fixed_shape_batches(built):
  _, sample_dir, _ = built
  records = tfds_builders.open_samples(sample_dir)
  batches = loader.BatchLoader(
      records,
      32,
      shuffle=True,
      seed=3,
      drop_remainder=False,
      process_index=0,
      process_count=1,
  )
  assert batches.steps_per_epoch == 4  # 114 samples
  index, _ = batches.epoch_indices(0)
  seen = []
  for step, batch in enumerate(batches.epoch(0)):
    assert batch.data.agent_xy.shape == (32, 4, 4, 2)
    assert batch.valid.shape == (32,)
    np.testing.assert_array_equal(
        batch.data.frame_index, records.read_batch(index[step]).frame_index
    )
    seen.extend(
        zip(
            batch.data.scene_index[batch.valid].tolist(),
            batch.data.frame_index[batch.valid].tolist(),
        )
    )
  expected = [(10 + s, f) for s, n in enumerate(NUM_FRAMES) for f in range(n)]
  assert sorted(seen) == expected


class CountingSource:
  """Wraps a real scene source, counting `read_scene` calls."""

  def __init__(self, source):
    self.source = source
    self.path, self.road_map = source.path, source.road_map
    self.num_scenes = source.num_scenes
    self.reads = 0

  def read_scene(self, index):
    self.reads += 1
    return self.source.read_scene(index)


@shared_data.needs_l5_sample
def test_real_l5_scene_round_trip_and_reuse(tmp_path):
  config = scene_records.real_l5_config()
  source = CountingSource(datasets.open_scene_source(str(REAL_ZARR), config))
  sample_dir = tfds_builders.build_sample_records(
      source, config.data, str(tmp_path)
  )
  scene_dir = tfds_builders.build_scene_records(
      source, config.data, str(tmp_path)
  )
  scene = source.source.read_scene(0)
  frames = int(scene.num_frames)
  want = jax.device_get(
      samples.samples_at_frames(
          scene, np.arange(scene.ego_yaw.shape[0]), _shape(config.data)
      )
  )
  records = tfds_builders.open_samples(sample_dir)
  assert len(records) == frames == 248
  scene_records.assert_same_tree(
      records.read_batch(range(frames)),
      jax.tree.map(lambda x: x[:frames], want),
  )
  scene_records.assert_same_tree(tfds_builders.open_scenes(scene_dir)[0], scene)
  key = records.metadata["record_key"]["source"]
  assert key["content"] == tfds_builders.path_digest(str(REAL_ZARR))
  reads = source.reads
  assert (
      tfds_builders.build_sample_records(source, config.data, str(tmp_path))
      == sample_dir
  )
  assert source.reads == reads  # reused: not a single scene read
