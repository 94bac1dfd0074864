"""Sweep results on disk: one JSON row per run, written atomically, and a summary.

Rows and summaries are written by `report.write_json` (NaN and inf as Python's
json writes them, so they read back as the same floats).

Layout of a sweep workdir:

  sweep.json                     the sweep config as run
  results/<cell>__seed<k>.json   one row per finished run (metrics + config)
  summary.csv / summary.json     per cell: seeds, mean and sample std over seeds, 95 %
                                 intervals (`intervals`)

Every row names the *edition* of the code that made it (`EDITION`). Code of a
new edition computes other numbers from the same config (new rasters and
targets), so a row of an earlier edition is kept as published but never taken
for a run of today's code; it can only be checked for its integrity
(`integrity_problems`). Rows without the field predate it: the first edition.
"""

from __future__ import annotations

import csv
import json
import os
from typing import Iterable


from avplan_jax import config_identity
from avplan_jax.evaluation import report
from avplan_jax.sweeps import run_groups

# Editions of the code that makes rows. Edition 1 made the study's first
# published rows. Edition 2 draws new rasters and targets (the performance
# work) and leaves the logging and checkpoint cadence out of a config's
# identity (`config_identity.BOOKKEEPING_FIELDS`), which rehashed every config.
FIRST_EDITION = 1
EDITION = 2
# Keys every row carries (`workflows.sweep_runner.execute`).
ROW_KEYS = ("cell", "seed", "run", "config", "config_hash", "metrics")


def row_edition(row: dict) -> int:
  """The edition of the code that made `row` (`FIRST_EDITION` if it says
  none: it was made before rows carried the field)."""
  return int(row.get("edition", FIRST_EDITION))


def integrity_problems(row: dict, file_name: str) -> list[str]:
  """What is wrong with a row as a record, whatever code made it: missing
  keys, a run name that is not its cell and seed or not its file's name, or
  a recorded config hash that is not the hash of its recorded config (the
  config as that row's code wrote it, so an earlier edition's row passes
  with the hash it was given). An empty list for a sound row."""
  missing = [key for key in ROW_KEYS if key not in row]
  if missing:
    return [f"{file_name}: no {', '.join(missing)}"]
  problems = []
  run = f"{row['cell']}__seed{row['seed']}"
  if row["run"] != run:
    problems.append(f"{file_name}: run {row['run']!r} is not its cell and seed")
  if file_name != f"{row['run']}.json":
    problems.append(f"{file_name}: holds run {row['run']!r}")
  if config_identity.stable_hash(row["config"]) != row["config_hash"]:
    problems.append(
        f"{file_name}: config_hash {row['config_hash']} is not the hash of "
        "its config (edited after it was made?)"
    )
  if not isinstance(row["metrics"], dict):
    problems.append(f"{file_name}: metrics is not a mapping")
  return problems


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
