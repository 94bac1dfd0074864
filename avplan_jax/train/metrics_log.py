"""Metrics as JSON lines: one JSON object per line, appended, flushed per record.

JSON lines survive a killed run (every complete line is a complete record) and
load with `pandas.read_json(path, lines=True)` or `read_records` below.
"""

from __future__ import annotations

import json
import math
import os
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


class MetricsWriter:
  """Appends records to `path` (only where `enabled`, e.g. process 0)."""

  def __init__(self, path: str, enabled: bool = True):
    self.path = path
    self._file = None
    if enabled:
      os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
      self._file = open(path, "a", encoding="utf-8")

  def write(self, record: Mapping[str, Any]):
    """Appends one record (a flat mapping of names to scalars/strings)."""
    if self._file is None:
      return
    self._file.write(json.dumps({k: _plain(v) for k, v in record.items()}) + "\n")
    self._file.flush()

  def close(self):
    if self._file is not None:
      self._file.close()
      self._file = None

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
