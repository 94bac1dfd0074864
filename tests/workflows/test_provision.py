"""Data provisioning: synthetic generation on demand, records, loaders, subsets."""

import collections
import os

import numpy as np
import pytest

from avplan_jax import config_identity
from avplan_jax.config_overrides import apply_overrides
from avplan_jax.sweeps import plan
from avplan_jax.workflows import provision
from configs import base
from configs.presets import quickstart

_DiskUsage = collections.namedtuple("_DiskUsage", "total used free")
# World seeds of data.world_seeds="per_run" at synthetic_seed 0: run seeds 0-2.
PINNED_PER_RUN_TRAIN_WORLDS = [684267408, 1934950578, 1038150100]
PINNED_PER_RUN_VAL_WORLD = 1511680211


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
  assert provision.synthetic_dir(config, "val") != provision.synthetic_dir(
      config, "train"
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
  assert provision.missing_data_bytes(config) == 3 * 543 * 2**20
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
  provision.check_disk_space(config)  # fits
  # Splits already generated count no more.
  for split in provision.SPLITS:
    os.makedirs(provision.synthetic_dir(config, split))
  assert provision.missing_data_bytes(config) == 0


def _world_config(mode, run_seed=0, base_seed=0):
  return apply_overrides(
      base.get_config(),
      {
          "data.world_seeds": mode,
          "data.synthetic_seed": base_seed,
          "seed": run_seed,
      },
  )


def test_shared_worlds_are_the_first_editions_for_every_run_seed():
  for run_seed in (0, 1, 2):
    config = _world_config("shared", run_seed)
    assert provision.world_seed(config, "train") == 0
    assert provision.world_seed(config, "val") == 1
    assert provision.synthetic_dir(config, "train").endswith(
        "synthetic/train_0.1h_seed0"
    )
    assert provision.synthetic_dir(config, "val").endswith(
        "synthetic/val_0.05h_seed1"
    )


def test_per_run_worlds_are_pinned():
  # The world fingerprint of the second edition, changed once on purpose from
  # the shared worlds (0 / 1): a change here regenerates every per-run world.
  train = [
      provision.world_seed(_world_config("per_run", s), "train")
      for s in range(3)
  ]
  val = provision.world_seed(_world_config("per_run", 0), "val")
  assert train == PINNED_PER_RUN_TRAIN_WORLDS
  assert val == PINNED_PER_RUN_VAL_WORLD


def test_per_run_training_worlds_never_collide_with_validation():
  config = _world_config("per_run")
  vals_of_bases = set()
  for base_seed in (0, 1, 7):
    config.data.synthetic_seed = base_seed
    train, vals = set(), set()
    for run_seed in range(-500, 5000):
      config.seed = run_seed
      train.add(provision.world_seed(config, "train"))
      vals.add(provision.world_seed(config, "val"))
    assert len(train) == 5500  # each run seed its own training world
    assert len(vals) == 1  # one validation world for every run seed
    (val,) = vals
    assert val % 2 == 1 and all(t % 2 == 0 for t in train)  # disjoint streams
    assert all(0 <= w < 2**31 for w in train | vals)
    vals_of_bases.add(val)
  assert len(vals_of_bases) == 3  # another base seed, another world


def test_an_unknown_world_seed_mode_is_refused():
  config = _world_config("per_run")
  config.data.world_seeds = "per_cell"
  with pytest.raises(ValueError, match=r"config\.data\.world_seeds='per_cell'"):
    provision.world_seed(config, "train")


def test_shared_worlds_leave_the_config_identity_unchanged():
  shared, per_run = _world_config("shared"), _world_config("per_run")
  assert "world_seeds" not in config_identity.as_json(shared)["data"]
  assert config_identity.differences(shared, per_run) == [
      ("data.world_seeds", config_identity.MISSING, "per_run")
  ]
  assert plan.training_key(shared) != plan.training_key(per_run)


def test_each_run_seed_generates_its_own_training_world(tmp_path, monkeypatch):
  from avplan_jax.synthetic.dataset import generate

  made = []
  monkeypatch.setattr(
      generate,
      "generate_dataset",
      lambda out, hours, seed: made.append((os.path.basename(out), seed)),
  )
  for run_seed in (0, 1):
    config = _world_config("per_run", run_seed)
    config.data.root = str(tmp_path)
    for split in provision.SPLITS:
      provision.dataset_path(config, split)
  train_0, val_0, train_1, val_1 = made
  assert train_0[1] != train_1[1] and val_0 == val_1
  assert train_0 == ("train_0.1h_seed684267408", 684267408)
  assert val_0 == ("val_0.05h_seed1511680211", 1511680211)
