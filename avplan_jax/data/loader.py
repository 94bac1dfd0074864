"""Host batches of random-access records (samples or scene logs), through Grain.

An epoch, built from Grain's pieces:

  records of the epoch -> global shuffle (`MapDataset.shuffle`, seed from
  (seed, epoch)) -> cut to whole global batches (training) or padded to them
  with the epoch's first record, flagged invalid (evaluation) -> global batches
  of record indices -> this process's contiguous block of each (`ShardOptions`,
  by default `ShardByJaxProcess`) -> one batched read per host batch, in
  `workers` processes (`mp_prefetch`) or in reader threads of this process.

So processes read disjoint records and take equally many steps; with padding
every record is evaluated exactly once and shapes never change. The blocks are
those of `sharding.process_local_slice` (the mesh's device order), so a global
batch is the same for any process count; workers read whole batches round
robin, so it ignores their number too. Resuming mid-phase:
`BatchLoader.phase_iterator`. The only host loader: the hand-written one of the
first edition's rows is gone (`check_loader_name`).
"""

from __future__ import annotations

import signal
from typing import Any, Iterator, NamedTuple, Sequence

import grain
import jax
import numpy as np

from avplan_jax.data import record_codec

# The one value `config.data.loader` accepts (it names the pipeline in a
# run's identity, so the field stays).
LOADER = "grain"
# The last commit that has the hand-written loader (`data.loader="builtin"`).
LAST_BUILTIN_COMMIT = "a4a8a3e"


def check_loader_name(name: str) -> None:
  """Raises ValueError unless `config.data.loader` is "grain"."""
  if name == LOADER:
    return
  if name == "builtin":
    raise ValueError(
        'config.data.loader="builtin": the hand-written loader was removed; '
        "the first edition's rows were made with it (they are kept as made "
        f"and checked for integrity only); commit {LAST_BUILTIN_COMMIT} is "
        f"the last that has it. Use {LOADER!r} (evaluation batches, being "
        "unshuffled, are the same with it)."
    )
  raise ValueError(f"config.data.loader={name!r}: expected {LOADER!r}")


class HostBatch(NamedTuple):
  """One process's slice of a global batch.

  Attributes:
    data: struct (`Sample` or `SceneLog`) with numpy leaves (host_batch, ...).
    valid: (host_batch,) bool, false for padding slots of a final partial batch.
  """

  data: Any
  valid: np.ndarray


def read_records(source, indices: Sequence[int]):
  """Struct with leaves (K, ...) of records at indices (K,) of a random-access source.

  Uses the source's batched `read_batch` when it has one (`tfds_builders.
  RecordSource` does), else stacks `source[i]`.
  """
  if hasattr(source, "read_batch"):
    return source.read_batch(indices)
  return record_codec.stack([source[int(i)] for i in indices])


def epoch_seed(seed: int, epoch: int) -> int:
  """Grain's shuffle seed (in [0, 2**32)) of `epoch`, drawn from (seed, epoch)."""
  return int(np.random.SeedSequence([seed, epoch]).generate_state(1)[0])


class _Position(grain.transforms.MapWithIndex):
  """(position in the epoch, record index) -> {"index", "valid"} (scalars)."""

  def __init__(self, num_real: int):
    self._num_real = num_real

  def map_with_index(self, position: int, record: int):
    return {
        "index": np.int64(record),
        "valid": np.bool_(position < self._num_real),
    }


class _ProcessBlock(grain.transforms.Map):
  """Global batch {"index": (G,), "valid": (G,)} -> this process's (G / P,) block.

  Contiguous blocks, not a stride over positions: the mesh lists devices by
  process, so process p's rows are rows p * G / P ... of the global batch.
  """

  def __init__(self, shard_index: int, host_batch_size: int):
    self._block = slice(
        shard_index * host_batch_size, (shard_index + 1) * host_batch_size
    )

  def map(self, batch):
    return {key: value[self._block] for key, value in batch.items()}


def _leave_sigint_to_the_parent(worker_index: int, worker_count: int):
  """Grain's worker_init_fn: a reader process ignores SIGINT.

  Ctrl-C signals the terminal's whole process group. The training process
  turns it into a stop after the step in flight (`train.interruption`) and
  stops its readers itself; a reader would die of KeyboardInterrupt, printing
  its traceback, and take the step in flight with it.
  """
  del worker_index, worker_count
  signal.signal(signal.SIGINT, signal.SIG_IGN)


class _ReadBatch(grain.transforms.MapWithIndex):
  """(step, {"index": (B,), "valid": (B,)}) -> (step, `HostBatch`).

  Runs where Grain puts it (a worker process or a reader thread); the source
  travels there pickled.
  """

  def __init__(self, source):
    self._source = source

  def map_with_index(self, step: int, batch):
    data = read_records(self._source, batch["index"])
    return np.int64(step), HostBatch(data, np.asarray(batch["valid"]))


class BatchLoader:
  """Fixed-shape host batches of a random-access record source, through Grain.

  The trainer's view: `for batch in loader.epoch(i)` runs `loader.steps_per_epoch`
  steps, each a `HostBatch` of `host_batch_size` records.

  Args:
    source: random-access records: `len(source)`, `source[i]` -> struct, and
      optionally `read_batch(indices)` (e.g. `tfds_builders.open_samples(...)`).
    global_batch_size: records per step over all processes; must divide evenly
      among the processes.
    shuffle: shuffle every epoch, Grain's global shuffle seeded from
      (seed, epoch) (`epoch_seed`).
    seed: shuffling seed.
    drop_remainder: drop the final partial global batch (training); otherwise it
      is padded and masked (evaluation).
    indices: records that make up an epoch (default all), e.g. a subset for
      fine-tuning or the first K scenes for closed loop.
    process_index, process_count: this process's shard; default
      `jax.process_index()` / `jax.process_count()`.
    prefetch: host batches read ahead (per worker, or by the reader threads).
    workers: reader processes (Grain `mp_prefetch`); 0 reads in threads of this
      process.

  Raises:
    ValueError: on an empty source, a batch size that does not divide among the
      processes, fewer records than one batch with drop_remainder, or a
      negative worker count.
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
      workers: int = 0,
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
    if workers < 0:
      raise ValueError(f"config.data.loader_workers={workers} must be >= 0")
    self._workers = workers
    if process_index is None and process_count is None:
      self._shard = grain.sharding.ShardByJaxProcess()
    else:
      self._shard = grain.sharding.ShardOptions(
          shard_index=self._process_index, shard_count=self._process_count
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

  def _epoch_positions(self, epoch: int) -> grain.MapDataset:
    """(steps_per_epoch,) host batches {"index": (B,) int64, "valid": (B,)}."""
    num = self.num_records
    order = grain.MapDataset.source(self._records)
    if self._shuffle:
      order = order.shuffle(seed=epoch_seed(self._seed, epoch))
    total = self.steps_per_epoch * self._global_batch_size
    if total <= num:
      order = order[:total]
    else:  # padding slots repeat the epoch's first record, flagged invalid
      padding = np.full((total - num,), order[0], dtype=np.int64)
      order = grain.MapDataset.concatenate(
          [order, grain.MapDataset.source(padding)]
      )
    positions = order.map_with_index(_Position(num))
    whole = positions.batch(self._global_batch_size, drop_remainder=True)
    return whole.map(
        _ProcessBlock(self._shard.shard_index, self.host_batch_size)
    )

  def _iterate(self, batches: grain.MapDataset):
    """A Grain iterator of (step, HostBatch) over `batches`, read ahead."""
    read = batches.map_with_index(_ReadBatch(self._source))
    if self._workers == 0:
      return iter(
          read.to_iter_dataset(
              grain.ReadOptions(
                  num_threads=max(self._prefetch, 1),
                  prefetch_buffer_size=self._prefetch,
              )
          )
      )
    return iter(
        read.to_iter_dataset(
            grain.ReadOptions(
                num_threads=1, prefetch_buffer_size=self._prefetch
            )
        ).mp_prefetch(
            grain.MultiprocessingOptions(
                num_workers=self._workers,
                per_worker_buffer_size=max(self._prefetch, 1),
            ),
            worker_init_fn=_leave_sigint_to_the_parent,
        )
    )

  def epoch_indices(self, epoch: int) -> tuple[np.ndarray, np.ndarray]:
    """This process's (steps_per_epoch, host_batch_size) indices and validity."""
    batches = list(self._epoch_positions(epoch))
    return (
        np.stack([b["index"] for b in batches]),
        np.stack([b["valid"] for b in batches]),
    )

  def epoch(self, epoch: int) -> Iterator[HostBatch]:
    """Yields the `steps_per_epoch` host batches of `epoch`, in order."""
    iterator = self._iterate(self._epoch_positions(epoch))
    try:
      for _, batch in iterator:
        yield batch
    finally:
      iterator.close()

  def phase_iterator(self, num_epochs: int):
    """Grain iterator of (step, HostBatch) over epochs 0 .. num_epochs - 1.

    Step s is batch s % steps_per_epoch of epoch s // steps_per_epoch, as in
    `epoch`. Its state (a few integers per worker) is saved with the Orbax
    checkpoint through `grain.checkpoint.CheckpointSave` / `CheckpointRestore`
    (`train.checkpoint.Checkpointer` does), so a killed run resumes at the next
    batch without reading the earlier ones; close it after.
    """
    if num_epochs < 1:
      raise ValueError(f"a phase has at least one epoch, got {num_epochs}")
    return self._iterate(
        grain.MapDataset.concatenate(
            [self._epoch_positions(e) for e in range(num_epochs)]
        )
    )


def train_loader(source, config, **overrides) -> BatchLoader:
  """Shuffled, remainder-dropping loader of `config.train.batch_size`."""
  check_loader_name(config.data.loader)
  kwargs = dict(
      global_batch_size=config.train.batch_size,
      shuffle=True,
      seed=config.seed,
      drop_remainder=True,
      workers=config.data.loader_workers,
  )
  return BatchLoader(source, **{**kwargs, **overrides})


def eval_loader(source, config, **overrides) -> BatchLoader:
  """In-order, padded loader of `config.eval.batch_size` (every record once)."""
  check_loader_name(config.data.loader)
  kwargs = dict(
      global_batch_size=config.eval.batch_size,
      shuffle=False,
      drop_remainder=False,
      workers=config.data.loader_workers,
  )
  return BatchLoader(source, **{**kwargs, **overrides})


def scene_loader(scene_source, config, **overrides) -> BatchLoader:
  """Padded, masked batches of the first `eval.closed_loop_scenes` scene logs."""
  check_loader_name(config.data.loader)
  count = config.eval.closed_loop_scenes
  count = len(scene_source) if count < 0 else min(count, len(scene_source))
  kwargs = dict(
      global_batch_size=config.eval.closed_loop_batch,
      shuffle=False,
      drop_remainder=False,
      indices=np.arange(count),
      workers=config.data.loader_workers,
  )
  return BatchLoader(scene_source, **{**kwargs, **overrides})
