"""What the training loop reads: a source of host batches, epoch by epoch.

A batch source is any object with

  steps_per_epoch: int            full global batches per epoch
  __call__(epoch) -> Iterator     this process's host batches of that epoch

Each host batch is a `structs.Sample` of numpy arrays whose leading dimension is
the per-process batch size (global batch / process count). The order of an
epoch must be a function of (seed, epoch) only, so that a resumed run, which
skips the first `step % steps_per_epoch` batches, sees the same data as an
uninterrupted one. `avplan_jax.data.loader` provides one over TFDS records;
`InMemoryBatchSource` below serves samples already in memory (tests, notebooks,
small fine-tuning sets).
"""

from __future__ import annotations

from typing import Iterator, Optional, Protocol

import jax
import numpy as np

from avplan_jax.data import structs
from avplan_jax.train import sharding


class BatchSource(Protocol):
  """The loop's view of a training or evaluation set (see the module docstring)."""

  steps_per_epoch: int

  def __call__(self, epoch: int) -> Iterator[structs.Sample]:
    ...


def epoch_order(num_examples: int, seed: int, epoch: int, shuffle: bool):
  """(num_examples,) int permutation of epoch `epoch`, a function of (seed, epoch)."""
  if not shuffle:
    return np.arange(num_examples)
  return np.random.default_rng([seed, epoch]).permutation(num_examples)


class InMemoryBatchSource:
  """Serves `samples` (leading dim K) in global batches of `global_batch_size`.

  Every epoch is a fresh permutation (or the stored order) of the K samples, cut
  into K // global_batch_size full batches (the remainder is dropped so shapes
  never change); this process receives its `process_local_slice` of each.
  """

  def __init__(self, samples: structs.Sample, global_batch_size: int,
               seed: int = 0, shuffle: bool = True,
               process_index: Optional[int] = None,
               process_count: Optional[int] = None):
    self._samples = jax.tree.map(np.asarray, samples)
    self._num_examples = int(self._samples.ego_future_xy.shape[0])
    process_count = jax.process_count() if process_count is None else process_count
    process_index = jax.process_index() if process_index is None else process_index
    if global_batch_size % process_count:
      raise ValueError(
          f"global batch size {global_batch_size} is not a multiple of the "
          f"process count {process_count}")
    self.steps_per_epoch = self._num_examples // global_batch_size
    if self.steps_per_epoch < 1:
      raise ValueError(
          f"{self._num_examples} samples cannot fill one batch of "
          f"{global_batch_size}")
    self._global_batch_size = global_batch_size
    self._local = sharding.process_local_slice(global_batch_size, process_index,
                                               process_count)
    self._seed = seed
    self._shuffle = shuffle

  def __call__(self, epoch: int) -> Iterator[structs.Sample]:
    order = epoch_order(self._num_examples, self._seed, epoch, self._shuffle)
    size = self._global_batch_size
    for batch in range(self.steps_per_epoch):
      index = order[batch * size:(batch + 1) * size][self._local]
      yield jax.tree.map(lambda field, index=index: field[index], self._samples)
