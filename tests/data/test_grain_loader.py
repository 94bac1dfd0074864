"""The Grain host pipeline: order, sharding, padding, workers, saved position."""

import json
import multiprocessing
import os
import signal
import time

import jax.numpy as jnp
import numpy as np
import optax
import pytest

from avplan_jax import config_identity
from avplan_jax.data import grain_loader
from avplan_jax.data import loader
from avplan_jax.workflows import provision
from avplan_jax.data import tfds_builders
from avplan_jax.sweeps import plan
from avplan_jax.train import checkpoint
from avplan_jax.train import step_data
from avplan_jax.train import run_config
from avplan_jax.train import state as state_lib
from configs import base
from tests import loader_records
from tests import scene_records
from tests.loader_records import BatchedRecordList
from tests.loader_records import epoch_ids
from tests.loader_records import RecordList


def _loader(num, batch, source=None, **kwargs):
  return loader_records.make_loader(
      grain_loader.GrainBatchLoader, num, batch, source, **kwargs
  )


def test_unshuffled_epoch_is_in_order_with_padded_masked_tail():
  loader_records.assert_unshuffled_epoch_in_order_with_padded_tail(
      grain_loader.GrainBatchLoader
  )


def test_shuffle_is_a_deterministic_permutation_per_seed_and_epoch():
  batches = _loader(50, 10, shuffle=True, seed=7, drop_remainder=True)
  first, valid = epoch_ids(batches.epoch(0))
  assert valid.all() and first.shape == (5, 10)
  again, _ = epoch_ids(
      _loader(50, 10, shuffle=True, seed=7, drop_remainder=True).epoch(0)
  )
  np.testing.assert_array_equal(first, again)
  np.testing.assert_array_equal(np.sort(first.ravel()), np.arange(50))
  second, _ = epoch_ids(batches.epoch(1))
  np.testing.assert_array_equal(np.sort(second.ravel()), np.arange(50))
  assert not np.array_equal(first, second)
  other_seed, _ = epoch_ids(
      _loader(50, 10, shuffle=True, seed=8, drop_remainder=True).epoch(0)
  )
  assert not np.array_equal(first, other_seed)
  # epoch_indices says what epoch() reads.
  index, _ = batches.epoch_indices(1)
  np.testing.assert_array_equal(index, second)


@pytest.mark.parametrize(
    "num, batch, processes", [(10, 4, 2), (23, 6, 3), (5, 8, 4)]
)
def test_eval_shards_are_disjoint_and_count_every_record_once(
    num, batch, processes
):
  loader_records.assert_eval_shards_count_every_record_once(
      grain_loader.GrainBatchLoader, num, batch, processes
  )


def test_train_shards_are_disjoint_and_equally_long():
  shards = loader_records.train_shard_ids(grain_loader.GrainBatchLoader)
  assert all(ids.shape == (3, 2) and valid.all() for ids, valid in shards)
  together = np.concatenate([ids.ravel() for ids, _ in shards])
  assert len(set(together.tolist())) == 18  # 3 full global batches; 4 dropped


@pytest.mark.parametrize("drop_remainder", [True, False])
@pytest.mark.parametrize("processes", [2, 4])
def test_process_shards_concatenate_to_the_single_process_batches(
    drop_remainder, processes
):
  # Process p holds the p-th contiguous block of each global batch (what the
  # mesh expects), so training sees the same batches with any process count.
  def epoch(process_index, process_count, e):
    """(steps, B / P) ids, validity and xy read, and epoch_indices' ids."""
    shard = _loader(
        37,  # not a multiple of 8: the kept tail is padded
        8,
        shuffle=True,
        seed=4,
        drop_remainder=drop_remainder,
        process_index=process_index,
        process_count=process_count,
    )
    read = list(shard.epoch(e))
    index, _ = shard.epoch_indices(e)
    ids, valid = epoch_ids(read)
    return ids, valid, np.stack([b.data["xy"] for b in read]), index

  for e in range(3):
    whole = epoch(0, 1, e)
    assert whole[1].all() == drop_remainder
    shards = [epoch(p, processes, e) for p in range(processes)]
    for part, want in enumerate(whole):
      joined = np.concatenate([shard[part] for shard in shards], axis=1)
      np.testing.assert_array_equal(joined, want)


def test_worker_processes_yield_the_batches_of_the_trainer_process():
  args = dict(shuffle=True, seed=5, drop_remainder=False)
  here, here_valid = epoch_ids(_loader(37, 4, **args).epoch(2))
  workers, workers_valid = epoch_ids(_loader(37, 4, workers=2, **args).epoch(2))
  np.testing.assert_array_equal(here, workers)
  np.testing.assert_array_equal(here_valid, workers_valid)


def test_reader_processes_leave_a_ctrl_c_to_the_trainer():
  # Ctrl-C signals the whole process group; the trainer stops after its step
  # (train.interruption) and needs its readers alive until then.
  iterator = _loader(12, 4, workers=1, seed=1).phase_iterator(2)
  try:
    steps = [int(next(iterator)[0])]
    readers = multiprocessing.active_children()
    assert readers
    for reader in readers:
      os.kill(reader.pid, signal.SIGINT)
    time.sleep(0.5)
    steps += [int(step) for step, _ in iterator]
  finally:
    iterator.close()
  assert steps == list(range(6))
  assert all(reader.exitcode in (None, 0) for reader in readers)


def test_phase_iterator_is_the_epochs_back_to_back():
  batches = _loader(22, 4, shuffle=True, seed=3, drop_remainder=True)
  steps, ids = [], []
  for step, batch in batches.phase_iterator(3):
    steps.append(int(step))
    ids.append(batch.data["id"])
  assert steps == list(range(15))  # 5 steps per epoch
  epochs = np.concatenate([epoch_ids(batches.epoch(e))[0] for e in range(3)])
  np.testing.assert_array_equal(np.stack(ids), epochs)


def test_a_restored_iterator_reads_only_from_the_next_batch():
  def fresh(source):
    return _loader(
        40, 4, source, shuffle=True, seed=1, drop_remainder=True, prefetch=0
    ).phase_iterator(2)

  reference = [b.data["id"] for _, b in fresh(BatchedRecordList(40))]
  running = fresh(BatchedRecordList(40))
  for _ in range(13):
    next(running)
  saved = running.get_state()
  source = BatchedRecordList(40)
  resumed = fresh(source)
  resumed.set_state(saved)
  step, batch = next(resumed)
  assert int(step) == 13
  np.testing.assert_array_equal(batch.data["id"], reference[13])
  assert source.batched_reads == 1  # nothing before step 13 was read


def test_checkpoint_saves_and_restores_the_data_position(tmp_path):
  state = state_lib.TrainState.create(
      apply_fn=None,
      params={"w": jnp.ones(2)},
      tx=optax.sgd(0.1),
      batch_stats={},
  )

  def fresh():
    return _loader(
        30, 3, shuffle=True, seed=4, drop_remainder=True, prefetch=0
    ).phase_iterator(2)

  running = fresh()
  for _ in range(4):
    next(running)
  with checkpoint.Checkpointer(str(tmp_path / "grain"), 1, keep=1) as saver:
    saver.save(state, 4, data_iterator=running)
    next(running)  # read after the save: not part of it
    saver.wait()
  with open(tmp_path / "grain" / "4" / "data" / "process_0-of-1.json") as f:
    assert json.load(f) == {"next_index": 4}
  resumed = fresh()
  with checkpoint.Checkpointer(str(tmp_path / "grain"), 1, keep=1) as saver:
    saver.restore(state, data_iterator=resumed)
  assert int(next(resumed)[0]) == 4
  # A checkpoint without a data position cannot set one.
  with checkpoint.Checkpointer(str(tmp_path / "plain"), 1, keep=1) as saver:
    saver.save(state, 1)
    saver.wait()
    with pytest.raises(FileNotFoundError, match="holds no data position"):
      saver.restore(state, data_iterator=fresh())


def test_phase_steps_refuse_a_position_of_another_step():
  data = _loader(12, 4, shuffle=True, drop_remainder=True).phase_iterator(2)
  got = [step for step, _ in step_data.phase_steps(data, 0, 6, 3)]
  assert got == list(range(6))
  data = _loader(12, 4, shuffle=True, drop_remainder=True).phase_iterator(2)
  with pytest.raises(
      ValueError, match="stands at step 0, the training state " "at step 2"
  ):
    list(step_data.phase_steps(data, 2, 6, 3))


def test_over_sample_records_with_a_worker_it_reads_what_the_records_hold(
    tmp_path,
):
  records = tfds_builders.open_samples(
      tfds_builders.build_sample_records(
          scene_records.ListSource(scene_records.straight_scenes()),
          scene_records.data_config(),
          data_dir=str(tmp_path),
      )
  )
  batches = grain_loader.GrainBatchLoader(
      records,
      16,
      shuffle=True,
      seed=2,
      drop_remainder=True,
      process_index=0,
      process_count=1,
      workers=1,
  )
  index, _ = batches.epoch_indices(0)
  got = list(batches.epoch(0))
  assert len(got) == batches.steps_per_epoch == len(records) // 16
  for step, batch in enumerate(got):
    scene_records.assert_same_tree(
        batch.data, loader.read_records(records, index[step])
    )


def test_config_chooses_the_loader():
  config = base.get_config()
  assert provision.loaders(config) is grain_loader  # the default
  config.data.loader = "builtin"
  assert provision.loaders(config) is loader
  config.data.loader = "grain"
  config.data.loader_workers = 3
  assert provision.loaders(config) is grain_loader
  made = grain_loader.train_loader(
      RecordList(10),
      config,
      global_batch_size=4,
      process_index=0,
      process_count=1,
  )
  assert made._workers == 3 and made.steps_per_epoch == 2
  config.data.loader = "tf.data"
  with pytest.raises(ValueError, match=r"config.data.loader='tf.data'"):
    provision.loaders(config)


def test_the_builtin_loader_leaves_the_identity_as_it_was():
  # Rows made before the loader fields existed ran the builtin loader: at
  # "builtin" and 0 workers the fields are not part of a config's identity.
  config = base.get_config()
  config.data.loader = "builtin"
  as_saved_before = config_identity.as_json(config)
  assert "loader" not in as_saved_before["data"]
  assert "loader_workers" not in as_saved_before["data"]
  old = json.loads(config.to_json_best_effort())
  del old["data"]["loader"], old["data"]["loader_workers"]
  assert config_identity.differences(old, config) == []
  assert config_identity.config_hash(old) == config_identity.config_hash(config)
  grain = base.get_config()  # the default
  assert config_identity.differences(old, grain) == [
      ("data.loader", config_identity.MISSING, "grain")
  ]
  assert plan.training_key(grain) != plan.training_key(config)


def test_a_run_saved_before_the_loader_fields_reloads_with_builtin(tmp_path):
  saved = json.loads(base.get_config().to_json_best_effort())
  del saved["data"]["loader"], saved["data"]["loader_workers"]
  (tmp_path / "config.json").write_text(json.dumps(saved))
  reloaded = run_config.load_run_config(str(tmp_path))
  assert reloaded.data.loader == "builtin"
  assert reloaded.data.loader_workers == 0
  saved["data"]["loader"] = "grain"  # a saved value is kept
  (tmp_path / "config.json").write_text(json.dumps(saved))
  assert run_config.load_run_config(str(tmp_path)).data.loader == "grain"
