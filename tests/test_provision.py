"""Data provisioning: synthetic generation on demand, records, loaders, subsets."""

import collections
import os

import numpy as np
import pytest

from avplan_jax.config_overrides import apply_overrides
from avplan_jax.workflows import provision
from configs import base
from configs.presets import quickstart

_DiskUsage = collections.namedtuple("_DiskUsage", "total used free")


@pytest.fixture(scope="module")
def config(tmp_path_factory):
  root = tmp_path_factory.mktemp("provision")
  return apply_overrides(
      quickstart.get_config(),
      {
          "data.root": str(root),
          "data.train_hours": 0.02,  # 3 scenes
          "data.val_hours": 0.01,  # 2 scenes
          "data.frame_stride": 4,
          "train.batch_size": 16,
          "eval.batch_size": 16,
          "eval.closed_loop_batch": 2,
          "finetune.train_fraction": 0.34,
      },
  )


def test_training_batches_have_fixed_shape_and_cover_scenes(config):
  batches = provision.training_batches(config)
  # 3 scenes x ceil(248 / 4) frames = 186 samples -> 11 full batches of 16.
  assert batches.steps_per_epoch == 186 // 16
  seen = set()
  for batch in batches(0):
    assert batch.ego_future_xy.shape == (16, 12, 2)
    seen.update(np.asarray(batch.scene_index).tolist())
  assert seen == {0, 1, 2}


def test_finetune_set_is_the_first_fraction_of_training_scenes(config):
  batches = provision.training_batches(config, finetune=True)
  assert provision.finetune_scene_count(3, 0.34) == 2
  assert batches.steps_per_epoch == (2 * 62) // 16
  scenes = {int(s) for b in batches(0) for s in b.scene_index}
  assert scenes == {0, 1}


def test_validation_is_another_city_and_padded(config):
  assert provision.synthetic_dir(config.data, "val") != provision.synthetic_dir(
      config.data, "train"
  )
  loader = provision.validation_batches(config)
  total = sum(int(b.valid.sum()) for b in loader.epoch(0))
  # 0.01 h = ceil(1.44) = 2 scenes, every 4th of 248 frames each.
  assert total == loader.num_records == 2 * 62
  scenes = provision.validation_scenes(config)
  assert scenes.num_records == 2


def test_l5_source_without_path_is_a_clear_error(config):
  l5 = apply_overrides(config, {"data.source": "l5"})
  with pytest.raises(ValueError, match="config.data.train_path"):
    provision.dataset_path(l5, "train")
  with pytest.raises(ValueError, match="unknown split"):
    provision.dataset_path(config, "test")


def test_source_hours_count_stored_frames(config):
  # 3 training scenes of 248 frames; the fine-tuning subset holds 2 of them.
  assert provision.source_hours(provision.scene_source(config, "train")) == (
      pytest.approx(3 * 248 / 36_000)
  )
  assert provision.source_hours(
      provision.scene_source(config, "train", finetune=True)
  ) == pytest.approx(2 * 248 / 36_000)


def _disk_with_free(free_bytes):
  return lambda path: _DiskUsage(10 * free_bytes, 9 * free_bytes, free_bytes)


def test_a_run_that_would_not_fit_says_so_before_writing(tmp_path, monkeypatch):
  config = base.get_config()
  data = config.data
  with data.unlocked():
    data.root = str(tmp_path / "data")
    data.train_hours, data.val_hours, data.frame_stride = 2.0, 1.0, 2
  # 3 h at frame_stride 2: 3 * (44 + 27 + 944 / 2) MiB.
  assert provision.missing_data_bytes(data) == 3 * 543 * 2**20
  seen = []

  def tiny_disk(path):
    seen.append(path)
    return _disk_with_free(100 * 2**20)(path)

  monkeypatch.setattr(provision.shutil, "disk_usage", tiny_disk)
  with pytest.raises(
      OSError,
      match=r"root=.*/data: it needs about 1\.6 GiB "
      r"\(0\.53 GiB per hour of driving at frame_stride=2\), "
      r"0\.1 GiB are free.*--config\.data\.root",
  ):
    provision.dataset_path(config, "train")
  assert seen == [str(tmp_path)]  # the folder that exists, root not yet made
  assert os.listdir(tmp_path) == []
  monkeypatch.setattr(
      provision.shutil, "disk_usage", _disk_with_free(2 * 2**30)
  )
  provision.check_disk_space(data)  # fits
  # Splits already generated count no more.
  for split in provision.SPLITS:
    os.makedirs(provision.synthetic_dir(data, split))
  assert provision.missing_data_bytes(data) == 0
