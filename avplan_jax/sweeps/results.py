"""Sweep results on disk: one JSON row per run, written atomically, and a summary.

Rows and summaries are written by `report.write_json` (NaN and inf as Python's
json writes them, so they read back as the same floats).

Layout of a sweep workdir:

  sweep.json                     the sweep config as run
  results/<cell>__seed<k>.json   one row per finished run (metrics + config)
  summary.csv / summary.json     per cell: seeds, mean and sample std over seeds, 95 %
                                 intervals (`intervals`)
"""

from __future__ import annotations

import csv
import json
import os
from typing import Iterable


from avplan_jax.evaluation import report
from avplan_jax.sweeps import run_groups


def result_path(workdir: str, run_name: str) -> str:
  return os.path.join(workdir, "results", f"{run_name}.json")


def read_rows(workdir: str) -> list[dict]:
  """All finished run rows of a sweep workdir, sorted by run name."""
  folder = os.path.join(workdir, "results")
  if not os.path.isdir(folder):
    return []
  rows = []
  for name in sorted(os.listdir(folder)):
    if name.endswith(".json"):
      with open(os.path.join(folder, name)) as f:
        rows.append(json.load(f))
  return rows


def _numeric_metrics(rows: Iterable[dict]) -> list[str]:
  keys = set()
  for row in rows:
    keys.update(
        k
        for k, v in row["metrics"].items()
        if isinstance(v, (int, float)) and not isinstance(v, bool)
    )
  return sorted(keys)


# Metrics whose 95 % interval the summary carries (`intervals.metric_interval`),
# with their "reactive_" variants where rows have them.
INTERVAL_METRICS = ("ade", "fde", "collision_rate", "off_reference_rate")


def _interval_columns(cell_rows: list[dict], metrics: list[str]) -> dict:
  from avplan_jax.sweeps import intervals  # pylint: disable=import-outside-toplevel

  columns = {}
  for key in INTERVAL_METRICS + tuple(
      intervals.REACTIVE + m for m in INTERVAL_METRICS
  ):
    if key in metrics:
      interval = intervals.metric_interval(cell_rows, key)
      columns[f"{key}_low"], columns[f"{key}_high"] = (
          interval.low,
          interval.high,
      )
  return columns


def summarise(rows: list[dict]) -> list[dict]:
  """Per cell: n seeds, mean / sample std (ddof 1, NaN with one seed) over
  seeds of every numeric metric (`run_groups.metric_stat`), and the 95 %
  interval ("_low", "_high") of `INTERVAL_METRICS` (see `intervals`)."""
  cells: dict[str, list[dict]] = {}
  for row in rows:
    cells.setdefault(row["cell"], []).append(row)
  metrics = _numeric_metrics(rows)
  summary = []
  for cell, cell_rows in cells.items():
    entry = {"cell": cell, "seeds": len(cell_rows)}
    for key in metrics:
      stat = run_groups.metric_stat(
          r["metrics"][key]
          for r in cell_rows
          if r["metrics"].get(key) is not None
      )
      entry[f"{key}_mean"], entry[f"{key}_std"] = stat.mean, stat.std
    entry.update(_interval_columns(cell_rows, metrics))
    summary.append(entry)
  return summary


def write_summary(workdir: str, summary: list[dict]) -> None:
  report.write_json(summary, os.path.join(workdir, "summary.json"))
  if not summary:
    return
  fields = list(summary[0].keys())
  for entry in summary[1:]:
    fields += [k for k in entry if k not in fields]
  tmp = os.path.join(workdir, f"summary.csv.tmp.{os.getpid()}")
  with open(tmp, "w", newline="") as f:
    writer = csv.DictWriter(f, fieldnames=fields)
    writer.writeheader()
    writer.writerows(summary)
  os.replace(tmp, os.path.join(workdir, "summary.csv"))
