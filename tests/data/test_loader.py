"""The host loader (Grain): order, sharding, padding, workers, saved position."""

import hashlib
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
from avplan_jax.data import loader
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
      loader.BatchLoader, num, batch, source, **kwargs
  )


def test_unshuffled_epoch_is_in_order_with_padded_masked_tail():
  loader_records.assert_unshuffled_epoch_in_order_with_padded_tail(
      loader.BatchLoader
  )


def test_steps_per_epoch():
  assert _loader(10, 4, drop_remainder=True).steps_per_epoch == 2
  assert _loader(10, 4).steps_per_epoch == 3
  assert _loader(12, 4).steps_per_epoch == 3
  assert _loader(12, 4, drop_remainder=True).steps_per_epoch == 3


def test_drop_remainder_gives_only_full_valid_batches():
  ids, valid = epoch_ids(_loader(10, 4, drop_remainder=True).epoch(0))
  np.testing.assert_array_equal(ids, [[0, 1, 2, 3], [4, 5, 6, 7]])
  assert valid.all()


def test_eval_padding_of_two_processes_exactly():
  # 10 records, global batch 4, 2 processes: the last global batch is
  # [8, 9, pad, pad]; process 0 holds [8, 9], process 1 only padding.
  ids0, valid0 = epoch_ids(
      _loader(10, 4, process_index=0, process_count=2).epoch(0)
  )
  ids1, valid1 = epoch_ids(
      _loader(10, 4, process_index=1, process_count=2).epoch(0)
  )
  np.testing.assert_array_equal(ids0, [[0, 1], [4, 5], [8, 9]])
  np.testing.assert_array_equal(ids1, [[2, 3], [6, 7], [0, 0]])
  np.testing.assert_array_equal(valid0, [[1, 1], [1, 1], [1, 1]])
  np.testing.assert_array_equal(valid1, [[1, 1], [1, 1], [0, 0]])


def test_batches_have_fixed_shapes_and_matching_data():
  for batch in _loader(7, 3).epoch(0):
    assert batch.data["id"].shape == (3,) and batch.valid.shape == (3,)
    assert batch.data["xy"].shape == (3, 2)
    np.testing.assert_array_equal(batch.data["xy"][:, 0], batch.data["id"])


def test_prefetch_yields_the_same_batches_as_synchronous_reads():
  sync, sync_valid = epoch_ids(
      _loader(37, 4, shuffle=True, seed=5, prefetch=0).epoch(2)
  )
  ahead, ahead_valid = epoch_ids(
      _loader(37, 4, shuffle=True, seed=5, prefetch=3).epoch(2)
  )
  np.testing.assert_array_equal(sync, ahead)
  np.testing.assert_array_equal(sync_valid, ahead_valid)


def test_batched_read_is_used_when_the_source_has_one():
  source = BatchedRecordList(10)
  batches = loader.BatchLoader(
      source,
      4,
      shuffle=False,
      drop_remainder=False,
      process_index=0,
      process_count=1,
  )
  ids, _ = epoch_ids(batches.epoch(0))
  assert source.batched_reads == 3
  np.testing.assert_array_equal(ids[2], [8, 9, 0, 0])


def test_indices_restrict_the_epoch():
  ids, valid = epoch_ids(_loader(10, 2, indices=[7, 3, 5]).epoch(0))
  np.testing.assert_array_equal(ids, [[7, 3], [5, 7]])
  np.testing.assert_array_equal(valid, [[1, 1], [1, 0]])


def test_bad_arguments_are_clear_errors():
  with pytest.raises(ValueError, match="multiple of the process count 3"):
    _loader(10, 4, process_count=3)
  with pytest.raises(ValueError, match="fewer than one global batch of 16"):
    _loader(10, 16, drop_remainder=True)
  with pytest.raises(ValueError, match="no records"):
    _loader(0, 4)
  with pytest.raises(ValueError, match=r"indices must lie in \[0, 10\)"):
    _loader(10, 4, indices=[3, 10])
  with pytest.raises(ValueError, match="process index 2"):
    _loader(10, 4, process_index=2, process_count=2)


def _batch_config(train, evaluate, scene_batch, scenes):
  """The base config with these training, evaluation and scene batch sizes
  and closed-loop scene count."""
  config = base.get_config()
  config.train.batch_size = train
  config.eval.batch_size = evaluate
  config.eval.closed_loop_batch = scene_batch
  config.eval.closed_loop_scenes = scenes
  return config


def test_config_factories():
  config = _batch_config(4, 3, 2, 3)
  train = loader.train_loader(
      RecordList(10), config, process_index=0, process_count=1
  )
  assert train.steps_per_epoch == 2 and train.host_batch_size == 4
  ids, _ = epoch_ids(train.epoch(0))
  assert len(set(ids.ravel().tolist())) == 8  # shuffled, remainder dropped
  evaluate = loader.eval_loader(
      RecordList(10), config, process_index=0, process_count=1
  )
  assert evaluate.steps_per_epoch == 4
  scenes = loader.scene_loader(
      RecordList(10), config, process_index=0, process_count=1
  )
  ids, valid = epoch_ids(scenes.epoch(0))
  np.testing.assert_array_equal(ids, [[0, 1], [2, 0]])
  np.testing.assert_array_equal(valid, [[1, 1], [1, 0]])
  config.eval.closed_loop_scenes = -1
  assert (
      loader.scene_loader(
          RecordList(5), config, process_index=0, process_count=1
      ).num_records
      == 5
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
      loader.BatchLoader, num, batch, processes
  )


def test_train_shards_are_disjoint_and_equally_long():
  shards = loader_records.train_shard_ids(loader.BatchLoader)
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
  batches = loader.BatchLoader(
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


def test_the_config_accepts_only_grain():
  config = base.get_config()
  assert config.data.loader == "grain"  # the default
  config.data.loader_workers = 3
  made = loader.train_loader(
      RecordList(10),
      config,
      global_batch_size=4,
      process_index=0,
      process_count=1,
  )
  assert made._workers == 3 and made.steps_per_epoch == 2
  config.data.loader = "builtin"  # removed: says so, and where it last was
  for make in (loader.train_loader, loader.eval_loader, loader.scene_loader):
    with pytest.raises(ValueError, match=r"removed.*first edition.*a4a8a3e"):
      make(RecordList(10), config, process_index=0, process_count=1)
  config.data.loader = "tf.data"
  with pytest.raises(ValueError, match=r"config.data.loader='tf.data'"):
    loader.eval_loader(RecordList(10), config)


# sha256 of the record ids below as the Grain loader yielded them at a4a8a3e
# (before the builtin loader went): the second edition's runs and the
# learning curves, being made meanwhile, train on exactly this order.
_ORDER_AT_A4A8A3E = (
    "ee22f585eb0cd3b7720349c2c0d8364777c1cb88b7dd2f61b8b3d5c469c446a6"
)


def test_the_batch_order_is_the_one_the_second_edition_trains_on():
  config = _batch_config(8, 6, 4, 5)
  seen = []
  for seed in (0, 3):
    config.seed = seed
    for count in (1, 2):
      for index in range(count):
        shard = dict(process_index=index, process_count=count)
        train = loader.train_loader(RecordList(37), config, **shard)
        seen += [epoch_ids(train.epoch(e)) for e in range(3)]
        resumed = train.phase_iterator(3)
        for _ in range(7):
          next(resumed)
        state = resumed.get_state()
        resumed.close()
        resumed = loader.train_loader(
            RecordList(37), config, **shard
        ).phase_iterator(3)
        resumed.set_state(state)
        seen.append(epoch_ids(batch for _, batch in resumed))
        resumed.close()
        evaluate = loader.eval_loader(RecordList(37), config, **shard)
        scenes = loader.scene_loader(RecordList(11), config, **shard)
        seen += [epoch_ids(evaluate.epoch(0)), epoch_ids(scenes.epoch(0))]
  digest = hashlib.sha256()
  for ids, valid in seen:
    digest.update(ids.astype(np.int64).tobytes() + valid.astype(bool).tobytes())
  assert digest.hexdigest() == _ORDER_AT_A4A8A3E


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
