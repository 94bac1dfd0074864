"""Host-side batch iterator over random-access records (samples or scene logs).

Every process computes the same global order for an epoch (a permutation drawn
from (seed, epoch), or the identity), cuts it into global batches, and reads only
its own contiguous slice of each global batch. So processes read disjoint records,
take the same number of steps, and need no communication; a resumed run replays
an epoch exactly from (seed, epoch).

Training drops the final partial global batch (`drop_remainder=True`). Evaluation
keeps it: the missing slots are filled with a real record (the epoch's first) and
flagged invalid in `HostBatch.valid`, so every record is evaluated exactly once
and batch shapes never change (one compiled step).
"""

from __future__ import annotations

import collections
import concurrent.futures
from typing import Any, Iterator, NamedTuple, Sequence

import jax
import numpy as np

from avplan_jax.data import record_codec


class HostBatch(NamedTuple):
  """One process's slice of a global batch.

  Attributes:
    data: struct (`Sample` or `SceneLog`) with numpy leaves (host_batch, ...).
    valid: (host_batch,) bool, false for padding slots of a final partial batch.
  """

  data: Any
  valid: np.ndarray


def epoch_order(num_records: int, seed: int, epoch: int, shuffle: bool):
  """(num_records,) int64 record order of an epoch: a permutation from (seed, epoch)."""
  if not shuffle:
    return np.arange(num_records, dtype=np.int64)
  generator = np.random.default_rng([seed, epoch])
  return generator.permutation(num_records).astype(np.int64)


def read_records(source, indices: Sequence[int]):
  """Struct with leaves (K, ...) of records at indices (K,) of a random-access source.

  Uses the source's batched `read_batch` when it has one (`tfds_builders.
  RecordSource` does), else stacks `source[i]`.
  """
  if hasattr(source, "read_batch"):
    return source.read_batch(indices)
  return record_codec.stack([source[int(i)] for i in indices])


class BatchLoader:
  """Fixed-shape host batches of a random-access record source, per epoch.

  The trainer's view: `for batch in loader.epoch(i)` runs `loader.steps_per_epoch`
  steps, each a `HostBatch` of `host_batch_size` records.

  Args:
    source: random-access records: `len(source)`, `source[i]` -> struct, and
      optionally `read_batch(indices)` (e.g. `tfds_builders.open_samples(...)`).
    global_batch_size: records per step over all processes; must divide evenly
      among the processes.
    shuffle: draw a new permutation from (seed, epoch) every epoch.
    seed: shuffling seed.
    drop_remainder: drop the final partial global batch (training); otherwise it
      is padded and masked (evaluation).
    indices: records that make up an epoch (default all), e.g. a subset for
      fine-tuning or the first K scenes for closed loop.
    process_index, process_count: this process's shard; default
      `jax.process_index()` / `jax.process_count()`.
    prefetch: batches read ahead by background threads (0 reads synchronously).

  Raises:
    ValueError: on an empty source, a batch size that does not divide among the
      processes, or fewer records than one batch with drop_remainder.
  """

  def __init__(
      self,
      source,
      global_batch_size: int,
      *,
      shuffle: bool,
      seed: int = 0,
      drop_remainder: bool,
      indices: Sequence[int] | None = None,
      process_index: int | None = None,
      process_count: int | None = None,
      prefetch: int = 2,
  ):
    self._source = source
    self._records = (
        np.arange(len(source), dtype=np.int64)
        if indices is None
        else np.asarray(indices, dtype=np.int64)
    )
    self._process_index = (
        jax.process_index() if process_index is None else process_index
    )
    self._process_count = (
        jax.process_count() if process_count is None else process_count
    )
    self._global_batch_size = global_batch_size
    self._shuffle, self._seed = shuffle, seed
    self._drop_remainder = drop_remainder
    self._prefetch = prefetch
    num = self._records.shape[0]
    where = getattr(source, "path", type(source).__name__)
    if num == 0:
      raise ValueError(f"{where}: no records to load")
    if self._records.min() < 0 or self._records.max() >= len(source):
      raise ValueError(f"{where}: indices must lie in [0, {len(source)})")
    if global_batch_size <= 0 or global_batch_size % self._process_count:
      raise ValueError(
          f"global batch size {global_batch_size} must be a positive "
          f"multiple of the process count {self._process_count}"
      )
    if not 0 <= self._process_index < self._process_count:
      raise ValueError(
          f"process index {self._process_index} not in "
          f"[0, {self._process_count})"
      )
    if drop_remainder and num < global_batch_size:
      raise ValueError(
          f"{where}: {num} records are fewer than one global batch "
          f"of {global_batch_size}; use a smaller batch or "
          f"drop_remainder=False"
      )

  @property
  def host_batch_size(self) -> int:
    return self._global_batch_size // self._process_count

  @property
  def num_records(self) -> int:
    return int(self._records.shape[0])

  @property
  def steps_per_epoch(self) -> int:
    full, partial = divmod(self.num_records, self._global_batch_size)
    return full if self._drop_remainder or not partial else full + 1

  def epoch_indices(self, epoch: int) -> tuple[np.ndarray, np.ndarray]:
    """This process's record indices for an epoch.

    Returns:
      (index, valid): (steps_per_epoch, host_batch_size) int64 source indices and
      bool validity (false for padding, which repeats the epoch's first record).
    """
    order = self._records[
        epoch_order(self.num_records, self._seed, epoch, self._shuffle)
    ]
    total = self.steps_per_epoch * self._global_batch_size
    valid = np.arange(total) < order.shape[0]
    padded = np.full((total,), order[0], dtype=np.int64)
    kept = min(total, order.shape[0])
    padded[:kept] = order[:kept]
    shape = (self.steps_per_epoch, self._process_count, self.host_batch_size)
    return (
        padded.reshape(shape)[:, self._process_index],
        valid.reshape(shape)[:, self._process_index],
    )

  def epoch(self, epoch: int) -> Iterator[HostBatch]:
    """Yields the `steps_per_epoch` host batches of `epoch`, in order."""
    index, valid = self.epoch_indices(epoch)
    if self._prefetch <= 0:
      for step in range(index.shape[0]):
        yield HostBatch(read_records(self._source, index[step]), valid[step])
      return
    with concurrent.futures.ThreadPoolExecutor(self._prefetch) as pool:
      pending = collections.deque()
      for step in range(index.shape[0]):
        pending.append(
            (pool.submit(read_records, self._source, index[step]), valid[step])
        )
        if len(pending) > self._prefetch:
          future, batch_valid = pending.popleft()
          yield HostBatch(future.result(), batch_valid)
      while pending:
        future, batch_valid = pending.popleft()
        yield HostBatch(future.result(), batch_valid)


def train_loader(source, config, **overrides) -> BatchLoader:
  """Shuffled, remainder-dropping loader of `config.train.batch_size`, `config.seed`."""
  kwargs = dict(
      global_batch_size=config.train.batch_size,
      shuffle=True,
      seed=config.seed,
      drop_remainder=True,
  )
  return BatchLoader(source, **{**kwargs, **overrides})


def eval_loader(source, config, **overrides) -> BatchLoader:
  """In-order, padded loader of `config.eval.batch_size` (every record once)."""
  kwargs = dict(
      global_batch_size=config.eval.batch_size,
      shuffle=False,
      drop_remainder=False,
  )
  return BatchLoader(source, **{**kwargs, **overrides})


def scene_loader(scene_source, config, **overrides) -> BatchLoader:
  """Loader of scene logs for vmapped closed-loop rollouts.

  Batches of `config.eval.closed_loop_batch` scenes over the first
  `config.eval.closed_loop_scenes` scenes (-1 = all), in order, padded and masked.
  """
  count = config.eval.closed_loop_scenes
  count = len(scene_source) if count < 0 else min(count, len(scene_source))
  kwargs = dict(
      global_batch_size=config.eval.closed_loop_batch,
      shuffle=False,
      drop_remainder=False,
      indices=np.arange(count),
  )
  return BatchLoader(scene_source, **{**kwargs, **overrides})
