"""The training metrics of one log interval: kept on the device until a log
or a checkpoint needs them, then checked for a non-finite loss and averaged.

Fetching a step's metrics would wait for the step; keeping them pending lets
the device run ahead between logs. A NaN/inf loss is found at the latest before
the next checkpoint, and named by its step, so no broken state is saved.
"""

from __future__ import annotations

import time
from typing import Optional

import jax
import numpy as np


def first_non_finite(losses) -> Optional[int]:
  """Index of the first NaN/inf in a 1-D sequence of losses, None if all finite."""
  bad = np.flatnonzero(~np.isfinite(np.asarray(losses, np.float64)))
  return int(bad[0]) if bad.size else None


class IntervalMetrics:
  """Device metrics of the steps since the last log, fetched only when needed."""

  def __init__(self, first_step: int):
    self.first_step = first_step  # 1-based number of the first pending step
    self.pending = []
    self.started = time.perf_counter()

  def add(self, metrics):
    self.pending.append(metrics)

  def check_finite(self, steps_per_epoch: int, phase: str):
    """Raises FloatingPointError naming the first step with a NaN/inf loss."""
    losses = [m["loss"] for m in jax.device_get(self.pending)]
    bad = first_non_finite(losses)
    if bad is None:
      return
    step = self.first_step + bad
    epoch, batch = divmod(step - 1, steps_per_epoch)
    raise FloatingPointError(
        f"{phase}: loss is {losses[bad]} at step {step} (epoch {epoch}, batch "
        f"{batch}); stopping before it reaches a checkpoint"
    )

  def summary(self, global_batch_size: int):
    """Means over the interval, the last learning rate and the throughput."""
    host = jax.device_get(self.pending)
    elapsed = time.perf_counter() - self.started
    record = {
        name: float(np.mean([m[name] for m in host]))
        for name in ("loss", "ade", "fde", "grad_norm")
    }
    record["learning_rate"] = float(host[-1]["learning_rate"])
    record["samples_per_s"] = len(host) * global_batch_size / max(elapsed, 1e-9)
    return record
