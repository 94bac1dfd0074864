"""Writing metrics files: JSON (nested), CSV (flat key/value and tables).

Metrics dicts hold Python/numpy scalars, lists and nested dicts. `write_json` is
the project's one JSON writer (evaluation metrics, sweep rows and summaries):
atomic, and a NaN metric (an empty denominator) or an infinite config field is
written as Python's json writes it (NaN, Infinity), so it reads back as the
same float; CSV writes NaN as "nan".
"""

from __future__ import annotations

import csv
import json
import os
from typing import Any, Iterable

import numpy as np

from avplan_jax import config_identity
from avplan_jax.data import structs


def to_jsonable(value: Any) -> Any:
  """Nested values with numpy scalars / arrays as plain JSON values.

  Non-finite floats stay floats: `write_json` writes them as NaN, Infinity and
  -Infinity, which `json.load` reads back as the same floats. (Files written
  before the writer was shared hold null for a NaN in an evaluation's
  metrics.json; every reader of metrics treats None as a missing value.)
  """
  if isinstance(value, dict):
    return {str(k): to_jsonable(v) for k, v in value.items()}
  if isinstance(value, (list, tuple)):
    return [to_jsonable(v) for v in value]
  if isinstance(value, np.ndarray):
    return to_jsonable(value.tolist())
  if isinstance(value, (np.bool_, bool)):
    return bool(value)
  if isinstance(value, (np.integer, int)):
    return int(value)
  if isinstance(value, (np.floating, float)):
    return float(value)
  if value is None or isinstance(value, str):
    return value
  raise TypeError(
      f"report: cannot write a {type(value).__name__} metric: {value!r}"
  )


def _prepare(path: str) -> str:
  path = os.path.abspath(path)
  os.makedirs(os.path.dirname(path), exist_ok=True)
  return path


def write_json(payload: Any, path: str) -> str:
  """Writes `to_jsonable(payload)` as sorted-key JSON; returns the absolute path.

  The text goes to a temporary file that is then renamed over `path`, so a
  reader (or a crash) never sees part of a file.
  """
  path = _prepare(path)
  tmp = f"{path}.tmp.{os.getpid()}"
  with open(tmp, "w", encoding="utf-8") as f:
    json.dump(to_jsonable(payload), f, indent=1, sort_keys=True)
  os.replace(tmp, path)
  return path


def write_text(text: str, path: str) -> str:
  """Writes `text` (UTF-8) to `path` through a renamed temporary file, as
  `write_json` does; returns the absolute path."""
  path = _prepare(path)
  tmp = f"{path}.tmp.{os.getpid()}"
  with open(tmp, "w", encoding="utf-8") as f:
    f.write(text)
  os.replace(tmp, path)
  return path


def write_metrics_csv(metrics: dict, path: str) -> str:
  """Writes the flattened `metrics` as rows "metric,value" ({"a": {"b": [1]}}
  -> "a.b.0,1"); returns the path."""
  path = _prepare(path)
  with open(path, "w", encoding="utf-8", newline="") as f:
    writer = csv.writer(f)
    writer.writerow(["metric", "value"])
    for name, value in config_identity.flatten(metrics, sequences=True).items():
      writer.writerow([name, value])
  return path


def write_table_csv(rows: Iterable[dict], path: str) -> str:
  """Writes dict rows (e.g. per-scene outcomes) with the union of their keys.

  Columns keep the first row's order, then new keys as they appear; a row
  missing a key leaves its cell empty.
  """
  rows = list(rows)
  columns = []
  for row in rows:
    columns += [k for k in row if k not in columns]
  path = _prepare(path)
  with open(path, "w", encoding="utf-8", newline="") as f:
    writer = csv.DictWriter(f, fieldnames=columns)
    writer.writeheader()
    writer.writerows(rows)
  return path


def step_error_rows(
    open_loop_metrics: dict, frame_rate_hz: float = structs.FRAME_RATE_HZ
) -> list[dict]:
  """Rows (step, time_s, error_m, count) of the open-loop per-step curve."""
  return [
      {
          "step": t + 1,
          "time_s": round((t + 1) / frame_rate_hz, 6),
          "error_m": error,
          "count": count,
      }
      for t, (error, count) in enumerate(
          zip(open_loop_metrics["step_error"], open_loop_metrics["step_count"])
      )
  ]
