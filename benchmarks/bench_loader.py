r"""The host loader (Grain): reader threads against worker processes, resume.

  python -m benchmarks.bench_loader [--scenes 8] [--batch 64] [--steps 24] \
      [--resume_step 20] [--workers 0,1,2]

Builds sample records with the base config's sizes from the real L5 scene
(repeated `--scenes` times as distinct scenes; hand-made scenes if it is
absent), then, in one sitting:

* host samples/s of a shuffled training epoch at `--batch`, with each of
  `--workers` reader processes (0 = 2 reader threads of this process).
  "first" is the wait for the first batch (worker processes start then),
  "steady" the rate over the later batches.
* the time from "resume at step `--resume_step`" to holding that step's batch:
  restoring the loader's position from an Orbax checkpoint and reading only
  that batch, against what a batch source without a saved position costs
  (the training loop reads and discards the epoch's earlier batches,
  `step_data.step_batches`; measured over the 0-worker loader).
"""

from __future__ import annotations

import os
import tempfile
import time

from absl import app
from absl import flags
import jax.numpy as jnp
import optax

from avplan_jax.data import datasets
from avplan_jax.data import loader
from avplan_jax.data import tfds_builders
from avplan_jax.train import checkpoint
from avplan_jax.train import step_data
from avplan_jax.train import state as state_lib
from benchmarks import bench_records
from configs import base

_SCENES = flags.DEFINE_integer("scenes", 8, "Scenes in the record set.")
_BATCH = flags.DEFINE_integer("batch", 64, "Host batch size.")
_STEPS = flags.DEFINE_integer("steps", 24, "Batches read per measurement.")
_RESUME_STEP = flags.DEFINE_integer(
    "resume_step", 20, "Step of the epoch a resumed run needs."
)
_WORKERS = flags.DEFINE_list(
    "workers", ["0", "1", "2"], "Grain reader process counts to measure."
)


def _records(data_dir: str):
  config = base.get_config()
  if os.path.isdir(bench_records.REAL_ZARR):
    source = bench_records.RepeatedSource(
        datasets.open_scene_source(bench_records.REAL_ZARR, config),
        _SCENES.value,
    )
    what = f"real L5 scene x{_SCENES.value}"
  else:
    source = bench_records.FactorySource(config.data, _SCENES.value)
    what = f"factory scenes x{_SCENES.value}"
  records = tfds_builders.open_samples(
      tfds_builders.build_sample_records(source, config.data, data_dir)
  )
  return records, what


def _read(batches, steps: int) -> tuple[float, float]:
  """(seconds to the first batch, samples/s over batches 2..steps)."""
  start = time.perf_counter()
  first = None
  for step, _ in enumerate(batches.epoch(0)):
    if step == 0:
      first = time.perf_counter()
    if step + 1 == steps:
      break
  done = time.perf_counter()
  return first - start, (steps - 1) * _BATCH.value / (done - first)


def _tiny_state():
  return state_lib.TrainState.create(
      apply_fn=None,
      params={"w": jnp.ones(2)},
      tx=optax.sgd(0.1),
      batch_stats={},
  )


def _resume_rereading(batches, step: int, folder: str) -> float:
  """Seconds from restoring checkpoint `step` (no data position) to holding
  batch `step`, read by skipping the epoch's earlier batches."""
  with checkpoint.Checkpointer(folder, 1, keep=1) as saver:
    saver.save(_tiny_state(), step)
    saver.wait()
  start = time.perf_counter()
  with checkpoint.Checkpointer(folder, 1, keep=1) as saver:
    saver.restore(_tiny_state())
  next(step_data.step_batches(batches, step, step + 1))
  return time.perf_counter() - start


def _resume_restoring(batches, step: int, folder: str) -> float:
  """Seconds from restoring checkpoint `step` (with its data position) to
  holding batch `step`."""
  running = batches.phase_iterator(1)
  for _ in range(step):
    next(running)
  with checkpoint.Checkpointer(folder, 1, keep=1) as saver:
    saver.save(_tiny_state(), step, data_iterator=running)
    saver.wait()
  running.close()
  start = time.perf_counter()
  resumed = batches.phase_iterator(1)
  with checkpoint.Checkpointer(folder, 1, keep=1) as saver:
    saver.restore(_tiny_state(), data_iterator=resumed)
  found, _ = next(resumed)
  seconds = time.perf_counter() - start
  resumed.close()
  assert int(found) == step, (int(found), step)
  return seconds


def main(argv):
  del argv
  print(
      f"load: {os.getloadavg()[0]:.1f} {os.getloadavg()[1]:.1f} "
      f"{os.getloadavg()[2]:.1f} on {os.cpu_count()} cores"
  )
  with tempfile.TemporaryDirectory() as data_dir:
    records, what = _records(os.path.join(data_dir, "records"))
    args = dict(
        shuffle=True,
        seed=0,
        drop_remainder=True,
        process_index=0,
        process_count=1,
    )
    steps = min(_STEPS.value, len(records) // _BATCH.value)
    print(
        f"records: {len(records)} samples ({what}); batch {_BATCH.value}, "
        f"{steps} batches per measurement"
    )
    made = {}
    for workers in (int(w) for w in _WORKERS.value):
      made[workers] = loader.BatchLoader(
          records, _BATCH.value, prefetch=2, workers=workers, **args
      )
      first, rate = _read(made[workers], steps)
      print(
          f"grain {workers} worker(s):    first {first * 1e3:6.0f} ms, "
          f"steady {rate:6.0f} samples/s"
      )
    threads = loader.BatchLoader(records, _BATCH.value, prefetch=2, **args)
    step = min(_RESUME_STEP.value, threads.steps_per_epoch - 1)
    seconds = _resume_rereading(threads, step, os.path.join(data_dir, "r"))
    print(
        f"resume at step {step}: rereading the epoch {seconds * 1e3:.0f} ms "
        f"(reads {step + 1} batches)"
    )
    for workers, batches in made.items():
      seconds = _resume_restoring(
          batches, step, os.path.join(data_dir, f"g{workers}")
      )
      print(
          f"resume at step {step}: grain {workers} worker(s) "
          f"{seconds * 1e3:.0f} ms (reads from step {step} on)"
      )


if __name__ == "__main__":
  app.run(main)
