"""Tiny record lists and epoch checks of the host loader's tests.

Any loader class taking `loader.BatchLoader`'s arguments promises the same
order, padding and sharding; these helpers read its batches and check them.
"""

import numpy as np


class RecordList:
  """Random-access records {"id": i, "xy": (2,)}; counts batched reads."""

  def __init__(self, num):
    self.num = num
    self.batched_reads = 0

  def __len__(self):
    return self.num

  def __getitem__(self, index):
    return {"id": np.int64(index), "xy": np.array([index, -index], np.float32)}


class BatchedRecordList(RecordList):

  def read_batch(self, indices):
    self.batched_reads += 1
    return {
        "id": np.asarray(indices, np.int64),
        "xy": np.stack([np.asarray(indices), -np.asarray(indices)], -1).astype(
            np.float32
        ),
    }


def epoch_ids(batches):
  """(steps, host_batch) ids and validity of an epoch's batches."""
  batches = list(batches)
  return (
      np.stack([b.data["id"] for b in batches]),
      np.stack([b.valid for b in batches]),
  )


def make_loader(loader_cls, num, batch, source=None, **kwargs):
  """A `loader_cls` over `RecordList(num)` (or `source`): one process, in
  order, the tail padded, unless kwargs say otherwise."""
  kwargs.setdefault("process_index", 0)
  kwargs.setdefault("process_count", 1)
  kwargs.setdefault("shuffle", False)
  kwargs.setdefault("drop_remainder", False)
  return loader_cls(
      RecordList(num) if source is None else source, batch, **kwargs
  )


def assert_unshuffled_epoch_in_order_with_padded_tail(loader_cls):
  """10 records in batches of 4: in order, the last batch padded and masked."""
  ids, valid = epoch_ids(make_loader(loader_cls, 10, 4).epoch(0))
  np.testing.assert_array_equal(ids, [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9, 0, 0]])
  np.testing.assert_array_equal(
      valid, [[1, 1, 1, 1], [1, 1, 1, 1], [1, 1, 0, 0]]
  )


def assert_eval_shards_count_every_record_once(
    loader_cls, num, batch, processes
):
  """The shards of `processes` (shuffled, tail padded) hold every record once,
  take the same number of steps and batches of batch / processes."""
  counts = np.zeros(num, int)
  steps = set()
  for p in range(processes):
    shard = make_loader(
        loader_cls,
        num,
        batch,
        shuffle=True,
        seed=1,
        process_index=p,
        process_count=processes,
    )
    ids, valid = epoch_ids(shard.epoch(4))
    assert ids.shape == (shard.steps_per_epoch, batch // processes)
    steps.add(shard.steps_per_epoch)
    np.add.at(counts, ids[valid], 1)
  assert steps == {-(-num // batch)}  # every process takes the same steps
  np.testing.assert_array_equal(counts, np.ones(num, int))


def train_shard_ids(loader_cls, num=22, batch=6, processes=3):
  """[(ids, valid)] of epoch 1 of each process's shuffled, remainder-dropped
  shard."""
  return [
      epoch_ids(
          make_loader(
              loader_cls,
              num,
              batch,
              shuffle=True,
              seed=2,
              drop_remainder=True,
              process_index=p,
              process_count=processes,
          ).epoch(1)
      )
      for p in range(processes)
  ]
