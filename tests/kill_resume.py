"""The SIGKILL harness of the resume tests (`test_checkpoint`, `test_grain_resume`).

A test module that doubles as a worker (`python -m tests.<module> WORKDIR`
trains into WORKDIR, slowly) is started in a subprocess and killed as soon as
its first checkpoint is complete, while this process trains the same run
uninterrupted for reference. The test then resumes the killed run and compares.
"""

import dataclasses
import os
import signal
import subprocess
import sys
import threading
import time

import jax
import numpy as np

from avplan_jax.train import batch_source
from avplan_jax.train import loop
from tests import training_fixtures

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_FIRST_CHECKPOINT_S = 120  # the worker's first checkpoint comes within this


class SlowSource:
  """Wraps a batch source, sleeping before each batch, so a run lasts long
  enough to be killed or signalled mid-way; a callable source without the
  wrapped one's phase iterator, so a resumed run rereads the epoch."""

  def __init__(self, source, seconds):
    self._source = source
    self._seconds = seconds
    self.steps_per_epoch = source.steps_per_epoch

  def __call__(self, epoch):
    for batch in batch_source.epoch_batches(self._source, epoch):
      time.sleep(self._seconds)
      yield batch


class SlowRecords(batch_source.InMemoryRecords):
  """In-memory records (the Grain loader's) that sleep before each batched
  read, for the same reason."""

  def __init__(self, samples, seconds):
    super().__init__(samples)
    self._seconds = seconds

  def read_batch(self, indices):
    time.sleep(self._seconds)
    return super().read_batch(indices)


def resume_config():
  """The tiny config of the resume runs: 2 epochs, checkpoint every 2 steps."""
  config = training_fixtures.tiny_config()
  config.train.log_every_steps = 1
  return config


def finalised_steps(workdir):
  """Sorted steps of the complete checkpoints of the run in `workdir`."""
  folder = loop.checkpoint_dir(workdir)
  if not os.path.isdir(folder):
    return []
  return sorted(int(name) for name in os.listdir(folder) if name.isdigit())


def _kill_after_first_checkpoint(worker, workdir, outcome):
  """Polls `workdir` and SIGKILLs `worker` as soon as a checkpoint is complete;
  records what happened in `outcome` (runs in a thread)."""
  deadline = time.monotonic() + _FIRST_CHECKPOINT_S
  while not finalised_steps(workdir):
    if worker.poll() is not None:
      outcome["error"] = "worker exited before its first checkpoint"
      return
    if time.monotonic() > deadline:
      outcome["error"] = f"no checkpoint within {_FIRST_CHECKPOINT_S} s"
      return
    time.sleep(0.02)
  worker.send_signal(signal.SIGKILL)
  outcome["steps_at_kill"] = finalised_steps(workdir)


@dataclasses.dataclass
class Killed:
  """What became of the worker: its exit code, the end of its stderr, and the
  killer's `outcome` ("error", or "steps_at_kill")."""

  returncode: int
  stderr: str
  outcome: dict


def train_while_killing(module, killed_dir, train_reference):
  """Runs worker `module` into `killed_dir`, killed after its first checkpoint,
  while `train_reference()` runs here; returns (its result, `Killed`).

  The two overlap: compiles are mostly single-threaded, so on 2 cores the
  reference costs little extra time.
  """
  worker = subprocess.Popen(
      [sys.executable, "-m", module, killed_dir],
      cwd=REPO_ROOT,
      stdout=subprocess.DEVNULL,
      stderr=subprocess.PIPE,
  )
  outcome = {}
  killer = threading.Thread(
      target=_kill_after_first_checkpoint, args=(worker, killed_dir, outcome)
  )
  killer.start()
  try:
    reference = train_reference()
    killer.join(timeout=_FIRST_CHECKPOINT_S + 30)
    returncode = worker.wait(timeout=30)
  finally:
    if worker.poll() is None:
      worker.kill()
      worker.wait()
    stderr = worker.stderr.read().decode()[-3000:]
    worker.stderr.close()
  return reference, Killed(returncode, stderr, outcome)


def assert_killed_after_a_checkpoint(killed: Killed):
  """The killer found a checkpoint and the worker died of its SIGKILL."""
  assert "error" not in killed.outcome, (killed.outcome, killed.stderr)
  assert killed.returncode == -signal.SIGKILL, killed.stderr


def assert_resumed_to_the_reference(resumed, reference, steps):
  """Both runs ended at `steps` with bitwise the same parameters and stats."""
  assert int(resumed.step) == int(reference.step) == steps
  jax.tree.map(np.testing.assert_array_equal, resumed.params, reference.params)
  jax.tree.map(
      np.testing.assert_array_equal, resumed.batch_stats, reference.batch_stats
  )
