"""Data provisioning: synthetic generation on demand, records, loaders, subsets."""

import numpy as np
import pytest

from avplan_jax.config_overrides import apply_overrides
from avplan_jax.data import provision
from configs.presets import quickstart


@pytest.fixture(scope="module")
def config(tmp_path_factory):
  root = tmp_path_factory.mktemp("provision")
  return apply_overrides(quickstart.get_config(), {
      "data.root": str(root), "data.train_hours": 0.02,  # 3 scenes
      "data.val_hours": 0.01,  # 2 scenes
      "data.frame_stride": 4, "train.batch_size": 16,
      "eval.batch_size": 16, "eval.closed_loop_batch": 2,
      "finetune.train_fraction": 0.34})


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
      config.data, "train")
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
      pytest.approx(3 * 248 / 36_000))
  assert provision.source_hours(
      provision.scene_source(config, "train", finetune=True)) == pytest.approx(
          2 * 248 / 36_000)
