"""Metrics as JSON lines: one JSON object per line, appended, flushed per record.

JSON lines survive a killed run (every complete line is a complete record) and
load with `pandas.read_json(path, lines=True)` or `read_records` below.

The same records can go to TensorBoard event files as well (the usual viewer of
JAX training runs: `tensorboard --logdir WORKDIR_OR_SWEEP_DIR`), one scalar per
numeric field, tagged "PHASE/NAME" at the record's step. They are written with
tensorboardX: protobuf and numpy only, where TensorFlow's own writer (tf.summary,
and clu's writers built on it) would pull in all of TensorFlow, which this
project otherwise never imports.
"""

from __future__ import annotations

import json
import math
import os
import time
from typing import Any, Mapping

import numpy as np


def _plain(value: Any):
  """JSON-ready form of a metric: numpy/jax scalars -> float or int, NaN -> str."""
  if isinstance(value, (str, bool)) or value is None:
    return value
  array = np.asarray(value)
  if array.ndim:
    return [_plain(v) for v in array.tolist()]
  if np.issubdtype(array.dtype, np.integer):
    return int(array)
  number = float(array)
  # Strict JSON has no NaN/Infinity; keep them readable instead of invalid.
  return number if math.isfinite(number) else str(number)


def scalars(record: Mapping[str, Any]) -> dict[str, float]:
  """The TensorBoard scalars of a record: {"PHASE/NAME": value} for every finite
  number other than its phase, step and epoch (the step is the x axis)."""
  phase = record.get("phase", "metrics")
  out = {}
  for name, value in record.items():
    if name in ("phase", "step", "epoch") or isinstance(value, (str, bool)):
      continue
    plain = _plain(value)
    if isinstance(plain, (int, float)):
      out[f"{phase}/{name}"] = float(plain)
  return out


def drop_records_after(path: str, step: int) -> int:
  """Rewrites the JSON-lines file `path` without its records of steps > `step`
  (and without a truncated last line); returns how many lines it dropped.

  A resumed run calls it with the restored step: what a stopped run logged past
  its checkpoint is logged again by the rerun, and each step should appear
  once. Records without a step are kept. The file is replaced atomically, so a
  run killed meanwhile leaves the old file or the new one.
  """
  if not os.path.exists(path):
    return 0
  with open(path, encoding="utf-8") as lines:
    kept, dropped = [], 0
    for line in lines:
      try:
        record = json.loads(line)
      except json.JSONDecodeError:
        if line.endswith("\n"):
          raise ValueError(f"{path}: malformed JSON line {line!r}") from None
        record = None  # the half-written last line of a killed run
      if record is None or record.get("step", step) > step:
        dropped += 1
      else:
        kept.append(line)
  if dropped:
    temporary = path + ".tmp"
    with open(temporary, "w", encoding="utf-8") as out:
      out.writelines(kept)
    os.replace(temporary, path)
  return dropped


def _subsecond_suffix() -> str:
  """ ".NNNNNNNNN", the nanoseconds of now, for an event file's name.

  tensorboardX names event files by the second and host and truncates an
  existing file of that name, so a run resumed within the second of the last
  one would erase its events. The suffix keeps the names apart and sorted in
  the order written, the order TensorBoard reads (and purges) them in.
  """
  return f".{time.time_ns() % 1_000_000_000:09d}"


class MetricsWriter:
  """Appends records to `path` (only where `enabled`, e.g. process 0), and to
  TensorBoard event files in `tensorboard_dir` if given.

  `start_step`: the step the run starts at (that of the checkpoint it resumed
  from, or 0). Records of later steps, left by an earlier attempt of the run,
  are dropped from `path` and hidden in TensorBoard (its purge step), so that
  every step is logged once.
  """

  def __init__(
      self,
      path: str,
      enabled: bool = True,
      tensorboard_dir: str | None = None,
      start_step: int | None = None,
  ):
    self.path = path
    self._file = None
    self._events = None
    if enabled:
      os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
      if start_step is not None:
        drop_records_after(path, start_step)
      self._file = open(path, "a", encoding="utf-8")
      if tensorboard_dir is not None:
        # Imported here, not at the top: it costs ~0.5 s of CPU, and every
        # command that imports the training loop (evaluate, sweep, study)
        # would pay it at start-up without writing an event file.
        import tensorboardX  # pylint: disable=import-outside-toplevel

        # TensorBoard hides the events of steps >= purge_step written before
        # this file's; the event files themselves stay as they are.
        self._events = tensorboardX.SummaryWriter(
            tensorboard_dir,
            purge_step=None if start_step is None else start_step + 1,
            filename_suffix=_subsecond_suffix(),
        )

  def write(self, record: Mapping[str, Any]):
    """Appends one record (a flat mapping of names to scalars/strings)."""
    if self._file is None:
      return
    self._file.write(
        json.dumps({k: _plain(v) for k, v in record.items()}) + "\n"
    )
    self._file.flush()
    if self._events is not None and "step" in record:
      for tag, value in scalars(record).items():
        self._events.add_scalar(tag, value, global_step=int(record["step"]))
      self._events.flush()  # as the JSON line: on disk once written

  def close(self):
    if self._file is not None:
      self._file.close()
      self._file = None
    if self._events is not None:
      self._events.close()
      self._events = None

  def __enter__(self):
    return self

  def __exit__(self, *exc):
    self.close()


def read_records(path: str) -> list[dict]:
  """All records of a JSON-lines file, in order (a truncated last line is skipped)."""
  records = []
  with open(path, encoding="utf-8") as lines:
    for line in lines:
      try:
        records.append(json.loads(line))
      except json.JSONDecodeError:
        if line.endswith("\n"):
          raise ValueError(f"{path}: malformed JSON line {line!r}") from None
  return records
