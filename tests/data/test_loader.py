"""Host batch iterator: shuffling, sharding, fixed shapes, eval padding."""

import numpy as np
import pytest

from avplan_jax.data import loader
from configs import base
from tests import loader_records
from tests.loader_records import BatchedRecordList
from tests.loader_records import epoch_ids
from tests.loader_records import RecordList


def _loader(num, batch, **kwargs):
  return loader_records.make_loader(loader.BatchLoader, num, batch, **kwargs)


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


def test_shuffle_is_a_deterministic_permutation_per_seed_and_epoch():
  batches = _loader(50, 10, shuffle=True, seed=7)
  first, _ = epoch_ids(batches.epoch(0))
  again, _ = epoch_ids(_loader(50, 10, shuffle=True, seed=7).epoch(0))
  np.testing.assert_array_equal(first, again)
  np.testing.assert_array_equal(np.sort(first.ravel()), np.arange(50))
  second, _ = epoch_ids(batches.epoch(1))
  np.testing.assert_array_equal(np.sort(second.ravel()), np.arange(50))
  assert not np.array_equal(first, second)
  other_seed, _ = epoch_ids(_loader(50, 10, shuffle=True, seed=8).epoch(0))
  assert not np.array_equal(first, other_seed)


def test_epoch_order():
  np.testing.assert_array_equal(
      loader.epoch_order(5, 0, 3, shuffle=False), np.arange(5)
  )
  order = loader.epoch_order(1000, 1, 2, shuffle=True)
  assert order.dtype == np.int64
  np.testing.assert_array_equal(np.sort(order), np.arange(1000))
  np.testing.assert_array_equal(order, loader.epoch_order(1000, 1, 2, True))
  assert not np.array_equal(order, np.arange(1000))


@pytest.mark.parametrize(
    "num, batch, processes", [(10, 4, 2), (23, 6, 3), (5, 8, 4)]
)
def test_eval_shards_are_disjoint_and_count_every_record_once(
    num, batch, processes
):
  loader_records.assert_eval_shards_count_every_record_once(
      loader.BatchLoader, num, batch, processes
  )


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


def test_train_shards_are_disjoint_and_cover_all_full_batches():
  shards = [
      ids for ids, _ in loader_records.train_shard_ids(loader.BatchLoader)
  ]
  together = np.concatenate([s.ravel() for s in shards])
  assert together.shape == (18,)  # 3 full global batches of 6; 4 dropped
  assert len(set(together.tolist())) == 18
  order = loader.epoch_order(22, 2, 1, shuffle=True)
  np.testing.assert_array_equal(np.sort(together), np.sort(order[:18]))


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


def test_config_factories():
  config = base.get_config()
  config.train.batch_size = 4
  config.eval.batch_size = 3
  config.eval.closed_loop_batch = 2
  config.eval.closed_loop_scenes = 3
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
