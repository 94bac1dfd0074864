"""What the training loop reads: a source of host batches, epoch by epoch.

A batch source has `steps_per_epoch` (global batches per epoch) and gives, for
an epoch index, an iterator over this process's host batches of that epoch,
either by being called, `source(epoch)` (e.g. `workflows.provision.TrainingBatches`),
or through a method, `source.epoch(epoch)` (e.g. `data.loader.BatchLoader`, over
TFDS records or over the in-memory samples of `in_memory_batches` below).

Each host batch is a `structs.Sample` of numpy arrays with the per-process batch
size as leading dimension, or a `loader.HostBatch` wrapping one with a
per-sample validity mask (evaluation pads its last batch; training batches
must be full). The order of an epoch must be a function of (seed, epoch) only,
so that a resumed run, which skips the first `step % steps_per_epoch` batches,
sees the same data as an uninterrupted one. A source may also offer a resumable
`phase_iterator(num_epochs)` (`data.loader.BatchLoader` does): the loop then
reads the phase from it and saves its position with each checkpoint instead.
"""

from __future__ import annotations

from typing import Iterator, Optional, Protocol, Union

import jax
import numpy as np

from avplan_jax.data import loader
from avplan_jax.data import structs


class CallableBatchSource(Protocol):
  """A batch source called with the epoch index."""

  steps_per_epoch: int

  def __call__(self, epoch: int) -> Iterator:
    ...


class EpochBatchSource(Protocol):
  """A batch source with an `epoch` method (`loader.BatchLoader`)."""

  steps_per_epoch: int

  def epoch(self, epoch: int) -> Iterator:
    ...


BatchSource = Union[CallableBatchSource, EpochBatchSource]


def epoch_batches(source: BatchSource, epoch: int) -> Iterator:
  """The host batches of `epoch` from either kind of batch source."""
  if callable(source):
    return iter(source(epoch))
  if hasattr(source, "epoch"):
    return iter(source.epoch(epoch))
  raise TypeError(
      f"{type(source).__name__} is not a batch source: it is neither callable "
      "with an epoch index nor has an epoch(epoch) method"
  )


def phase_iterator(source: BatchSource, num_epochs: int):
  """The source's resumable iterator of (step, host batch) over a phase's
  epochs (`loader.BatchLoader.phase_iterator`), None if it has none
  (the training loop then skips to a resumed step by reading epoch batches)."""
  make = getattr(source, "phase_iterator", None)
  return None if make is None else make(num_epochs)


def unpack(host_batch) -> tuple[structs.Sample, Optional[np.ndarray]]:
  """(samples, valid) of a host batch: valid is the (B,) bool mask of a
  `loader.HostBatch`, None for a bare `Sample` (all valid)."""
  if isinstance(host_batch, loader.HostBatch):
    return host_batch.data, np.asarray(host_batch.valid, bool)
  return host_batch, None


class InMemoryRecords:
  """Random-access records over samples held in memory (leading dim K).

  The record-source interface of `loader.BatchLoader`: len, [i], read_batch.
  """

  def __init__(self, samples: structs.Sample):
    self._samples = jax.tree.map(np.asarray, samples)
    self.path = "in-memory samples"  # named by the loader's errors

  def __len__(self) -> int:
    return int(self._samples.ego_future_xy.shape[0])

  def __getitem__(self, index: int) -> structs.Sample:
    return jax.tree.map(lambda field: field[index], self._samples)

  def read_batch(self, indices) -> structs.Sample:
    indices = np.asarray(indices)
    return jax.tree.map(lambda field: field[indices], self._samples)


def in_memory_batches(
    samples: structs.Sample,
    global_batch_size: int,
    *,
    seed: int = 0,
    shuffle: bool = True,
    drop_remainder: bool = True,
    process_index: Optional[int] = None,
    process_count: Optional[int] = None,
) -> loader.BatchLoader:
  """A batch source over in-memory `samples` (tests, notebooks, small sets).

  Epochs are permutations drawn from (seed, epoch) (or the stored order), cut
  into global batches of which this process gets its contiguous slice.
  """
  return loader.BatchLoader(
      InMemoryRecords(samples),
      global_batch_size,
      shuffle=shuffle,
      seed=seed,
      drop_remainder=drop_remainder,
      process_index=process_index,
      process_count=process_count,
      prefetch=0,
  )
