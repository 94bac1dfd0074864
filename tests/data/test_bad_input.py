"""Broken L5 stores and checkpoints: each kind of bad input gives a clear
error or is counted.

The stores are small hand-made zarr 2 groups (`l5_store_factory`), broken on disk;
the checkpoints are those of `test_evaluate.make_workdir`.
"""

import pathlib
import shutil

import jax.numpy as jnp
import numpy as np
import optax
import pytest

from avplan_jax.data import l5_format
from avplan_jax.data import l5_zarr
from avplan_jax.model import planner
from avplan_jax.pipeline.raster import rasterize
from avplan_jax.train import checkpoint
from avplan_jax.train import state as state_lib
from tests import l5_store_factory as factory
from tests import planner_weights
from tests.workflows import test_evaluate

L5FormatError = l5_zarr.L5FormatError


def _open(tmp_path, records, **write):
  return l5_zarr.L5ZarrDataset(
      factory.write_store(tmp_path / "d.zarr", records, **write),
      factory.read_options(),
  )


def _stats(tmp_path, records):
  return _open(tmp_path, records).read_scene(0)


def test_path_that_is_not_a_dataset(tmp_path):
  with pytest.raises(FileNotFoundError, match="missing.zarr: no such dataset"):
    l5_zarr.L5ZarrDataset(tmp_path / "missing.zarr")
  (tmp_path / "plain").mkdir()
  with pytest.raises(
      L5FormatError, match=r"plain: not an L5 dataset.*\.zgroup"
  ):
    l5_zarr.L5ZarrDataset(tmp_path / "plain")
  (tmp_path / "v3.zarr").mkdir()
  (tmp_path / "v3.zarr" / ".zgroup").write_text('{"zarr_format": 3}')
  with pytest.raises(L5FormatError, match="v3.zarr: not a readable zarr group"):
    l5_zarr.L5ZarrDataset(tmp_path / "v3.zarr")
  (tmp_path / "file.zarr").write_text("hello")
  with pytest.raises(L5FormatError, match="file.zarr: not an L5 dataset"):
    l5_zarr.L5ZarrDataset(tmp_path / "file.zarr")


def test_missing_array_is_named(tmp_path):
  records = factory.scene_records()
  del records["traffic_light_faces"]
  with pytest.raises(
      L5FormatError, match=r"d.zarr: missing array 'traffic_light_faces'"
  ):
    _open(tmp_path, records)


def test_wrong_field_dtype_names_array_field_and_both_dtypes(tmp_path):
  wrong = np.dtype(
      [
          (name, np.float64 if name == "yaw" else dtype)
          for name, (dtype, _) in l5_format.AGENT_DTYPE.fields.items()
      ]
  )
  with pytest.raises(
      L5FormatError,
      match=r"array 'agents' field 'yaw': "
      r"expected dtype float32, found float64",
  ):
    _open(tmp_path, factory.scene_records(), dtypes={"agents": wrong})


def test_missing_field_is_named(tmp_path):
  records = factory.scene_records()
  names = [n for n in l5_format.FRAME_DTYPE.names if n != "ego_rotation"]
  frames = np.zeros(
      len(records["frames"]),
      np.dtype([(n, l5_format.FRAME_DTYPE.fields[n][0]) for n in names]),
  )
  for name in names:
    frames[name] = records["frames"][name]
  records["frames"] = frames
  with pytest.raises(
      L5FormatError, match=r"array 'frames' has no field 'ego_rotation'"
  ):
    _open(tmp_path, records)


def test_unreadable_array_metadata(tmp_path):
  path = factory.write_store(tmp_path / "d.zarr", factory.scene_records())
  (tmp_path / "d.zarr" / "agents" / ".zarray").write_text("{not json")
  with pytest.raises(L5FormatError, match=r"array 'agents' has unreadable"):
    l5_zarr.L5ZarrDataset(path)


@pytest.mark.parametrize("damage", ["truncate", "garbage", "delete"])
def test_broken_chunk_names_array_chunk_and_path(tmp_path, damage):
  records = factory.scene_records(frames_per_scene=(5,))
  dataset = _open(tmp_path, records, chunks={"agents": 4})
  chunk = tmp_path / "d.zarr" / "agents" / "1"
  if damage == "truncate":
    chunk.write_bytes(chunk.read_bytes()[:20])
  elif damage == "garbage":
    chunk.write_bytes(b"\x00" * 64)
  else:
    chunk.unlink()
  word = "missing" if damage == "delete" else "truncated or corrupt"
  with pytest.raises(
      L5FormatError, match=rf"d.zarr: array 'agents' chunk 1 .*{word}"
  ):
    dataset.read_scene(0)


def test_non_finite_rows_are_skipped_and_counted(tmp_path):
  records = factory.scene_records(frames_per_scene=(3,))
  agents = records["agents"]
  agents["centroid"][0, 1] = np.nan
  agents["yaw"][3] = np.inf
  agents["velocity"][4, 0] = -np.inf
  scene, stats = _stats(tmp_path, records)
  assert stats["rows_nonfinite"] == 3 and stats["agent_rows_kept"] == 3
  np.testing.assert_array_equal(
      scene.agent_valid[:3, :2], [[False, True], [True, False], [False, True]]
  )
  assert (
      np.isfinite(scene.agent_xy).all() and np.isfinite(scene.agent_yaw).all()
  )


def test_zero_or_negative_extent_rows_are_skipped_and_counted(tmp_path):
  records = factory.scene_records(frames_per_scene=(2,))
  records["agents"]["extent"][0] = (0.0, 2.0, 1.5)
  records["agents"]["extent"][3] = (4.0, -1.0, 1.5)
  records["agents"]["extent"][1] = (4.0, 2.0, 0.0)  # height is not used
  scene, stats = _stats(tmp_path, records)
  assert stats["rows_bad_extent"] == 2
  np.testing.assert_array_equal(
      scene.agent_valid[:2, :2], [[False, True], [True, False]]
  )


def test_frames_without_agents_are_fine_and_counted(tmp_path):
  records = factory.scene_records(frames_per_scene=(3,))
  # Frame 1 gives its two rows to frame 2: intervals [0, 2), [2, 2), [2, 6).
  records["frames"]["agent_index_interval"][1] = (2, 2)
  records["frames"]["agent_index_interval"][2] = (2, 6)
  scene, stats = _stats(tmp_path, records)
  assert stats["frames_without_agents"] == 1
  assert not scene.agent_valid[1].any()


def test_short_scene_is_flagged_not_refused(tmp_path):
  scene, stats = _stats(tmp_path, factory.scene_records(frames_per_scene=(4,)))
  assert stats["short_scene"] == 1 and int(scene.num_frames) == 4


def test_non_contiguous_frame_intervals_name_the_frame(tmp_path):
  records = factory.scene_records(frames_per_scene=(3,))
  records["frames"]["agent_index_interval"][2] = (5, 6)
  with pytest.raises(
      L5FormatError,
      match=r"frame 2 agent_index_interval \[5, 6\) "
      r"does not start where frame 1 ends \(4\)",
  ):
    _stats(tmp_path, records)


def test_reversed_and_out_of_bounds_intervals(tmp_path):
  records = factory.scene_records(frames_per_scene=(3,))
  records["frames"]["traffic_light_faces_index_interval"][1] = (1, 0)
  with pytest.raises(
      L5FormatError,
      match=r"frame 1 traffic_light_faces_index_"
      r"interval \[1, 0\) has end < start",
  ):
    _stats(tmp_path, records)
  records = factory.scene_records(frames_per_scene=(3,))
  records["frames"]["agent_index_interval"][2] = (4, 9)
  with pytest.raises(L5FormatError, match=r"frame 2 .* is outside \[0, 6\]"):
    _stats(tmp_path, records)


def test_scene_intervals_checked_on_opening(tmp_path):
  records = factory.scene_records(frames_per_scene=(3, 2))
  records["scenes"]["frame_index_interval"][1] = (3, 7)
  with pytest.raises(
      L5FormatError,
      match=r"scene 1 frame_index_interval \[3, 7\) " r"is outside \[0, 5\]",
  ):
    _open(tmp_path, records)
  records["scenes"]["frame_index_interval"][1] = (3, 3)
  with pytest.raises(L5FormatError, match=r"scene 1 .* is empty"):
    _open(tmp_path, records)


def test_non_finite_ego_pose_is_an_error(tmp_path):
  records = factory.scene_records(frames_per_scene=(3,))
  records["frames"]["ego_rotation"][2, 0, 0] = np.nan
  with pytest.raises(
      L5FormatError, match=r"frame 2 of scene 0 has a non-finite " r"ego pose"
  ):
    _stats(tmp_path, records)


def test_track_id_beyond_int32_is_an_error(tmp_path):
  records = factory.scene_records(frames_per_scene=(2,))
  records["agents"]["track_id"][1] = 2**40
  with pytest.raises(
      L5FormatError, match=r"track_id' value 1099511627776 " r"exceeds int32"
  ):
    _stats(tmp_path, records)


def test_scene_index_out_of_range(tmp_path):
  dataset = _open(tmp_path, factory.scene_records())
  with pytest.raises(IndexError, match=r"scene 1 out of range \[0, 1\)"):
    dataset.read_scene(1)


def test_bad_options_name_the_config_field():
  with pytest.raises(ValueError, match="config.data.label_threshold"):
    factory.read_options(label_threshold=1.5)
  with pytest.raises(ValueError, match="config.data.max_scene_agents"):
    factory.read_options(max_scene_agents=0)


def test_timestamp_gaps_are_counted(tmp_path):
  records = factory.scene_records(frames_per_scene=(5,))
  records["frames"]["timestamp"][3:] += 3 * l5_format.TIMESTAMP_STEP_NS  # 0.4 s
  records["frames"]["timestamp"][4] -= (
      l5_format.TIMESTAMP_STEP_NS // 4
  )  # 0.075 s
  assert _stats(tmp_path, records)[1]["timestamp_gaps"] == 1


@pytest.fixture(scope="module")
def saved_workdir(tmp_path_factory):
  """A workdir with one checkpoint (of step test_evaluate.STEP)."""
  return pathlib.Path(
      test_evaluate.make_workdir(tmp_path_factory.mktemp("saved"))
  )


def _largest_array_file(item_dir):
  files = (item_dir / "ocdbt.process_0" / "d").iterdir()
  return max(files, key=lambda p: p.stat().st_size)


def _damage(step_dir, how):
  model = step_dir / "model"
  if how == "truncate":  # a copy or a save cut short
    array_file = _largest_array_file(model)
    array_file.write_bytes(array_file.read_bytes()[:100])
  elif how == "delete":
    (model / "_METADATA").unlink()
  else:  # other bytes of the same length (a disk error, a botched sync)
    array_file = _largest_array_file(model)
    array_file.write_bytes(b"\xa5" * array_file.stat().st_size)


def _template(workdir):
  """The train state the checkpoint was saved from, as a restore target."""
  config = test_evaluate.tiny_config(workdir)
  model = planner.planner_from_config(config)
  channels = rasterize.num_channels(
      rasterize.RasterParams.from_config(config.raster)
  )
  variables = planner_weights.random_variables(model, (1, 32, 32, channels))
  return state_lib.create_train_state(model, optax.sgd(0.1), variables)


@pytest.mark.parametrize("how", ["truncate", "delete", "garbage"])
def test_damaged_checkpoint_is_named_with_what_to_do(
    saved_workdir, tmp_path, how
):
  workdir = tmp_path / "run"
  shutil.copytree(saved_workdir, workdir)
  directory = workdir / "checkpoints"
  step = test_evaluate.STEP
  step_dir = directory / str(step)
  _damage(step_dir, how)
  expected = (
      rf"checkpoint {step_dir} \(step {step}\) is damaged: .*delete {step_dir}"
  )
  template = _template(tmp_path)
  with checkpoint.Checkpointer(str(directory), 1, 2) as reader:
    with pytest.raises(checkpoint.DamagedCheckpointError, match=expected):
      reader.restore(template)  # resuming a training
  with pytest.raises(checkpoint.DamagedCheckpointError, match=expected):
    checkpoint.restore_variables(  # fine-tuning, evaluating
        str(directory),
        {"params": template.params, "batch_stats": template.batch_stats},
    )


def test_checkpoint_of_another_model_is_not_called_damaged(saved_workdir):
  template = _template(saved_workdir)
  other = {"params": {**template.params, "extra": jnp.zeros(3)}}
  other["batch_stats"] = template.batch_stats
  with pytest.raises(ValueError, match="tree structures do not match") as e:
    checkpoint.restore_variables(str(saved_workdir / "checkpoints"), other)
  assert not isinstance(e.value, checkpoint.DamagedCheckpointError)
