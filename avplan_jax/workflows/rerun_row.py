"""Rerunning one committed result row and comparing its metrics.

A row (results/<sweep>/results/<cell>__seed<k>.json) records the config that
made it, the edition of the code (`sweeps.results.row_edition`), and, since
rows carry it, the software (`environment`: constraints hash and package
versions); the part that made it names its code commit in the sweep's
parts.csv. `rerun` runs that config again in a scratch workdir through the
ordinary runner, and `compare_metrics` puts each recorded metric beside the
rerun's. Where the row was made by other code or other packages a difference
is expected: `provenance_notes` says which, so a differing metric is never
read as a failed rerun without its reason.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
from typing import Mapping, Optional

import ml_collections

from avplan_jax import config_identity
from avplan_jax import config_overrides
from avplan_jax.sweeps import plan
from avplan_jax.sweeps import results
from avplan_jax.workflows import provision
from avplan_jax.workflows import run_environment
from avplan_jax.workflows import study
from avplan_jax.workflows import sweep_runner as runner

# Metrics that time the run, not what it computed: shown, never judged.
WALL_TIME_METRICS = ("train_seconds",)
DEFAULT_RTOL = 1e-6
DEFAULT_ATOL = 1e-9
WITHIN, DIFFERS, NOT_JUDGED = "within tolerance", "differs", "not judged"
# Why a row made on another CPU may not rerun to its numbers.
CPU_REASON = "XLA compiles for the CPU it runs on"
CPU_DRIFT = "round differently and drift"


@dataclasses.dataclass(frozen=True)
class MetricComparison:
  """One metric, recorded against rerun (None where a side lacks it)."""

  name: str
  recorded: object
  rerun: object
  difference: Optional[float]
  verdict: str  # WITHIN, DIFFERS or NOT_JUDGED


def row_config(
    row: Mapping, data_root: Optional[str] = None
) -> ml_collections.ConfigDict:
  """The resolved config of a row: configs/base.py with the row's recorded
  fields (and each neutral field it lacks at its neutral value, the value it
  ran at). `data_root`: where the generated data lives (rows do not record
  it: it names a folder, not what is computed); default base's."""
  from configs import base  # pylint: disable=g-import-not-at-top

  fields = config_identity.with_neutral_fields(
      config_identity.flatten(row["config"])
  )
  if data_root is not None:
    fields["data.root"] = str(data_root)
  return config_overrides.apply_overrides(
      base.get_config(), fields, where=f"row {row.get('run')}"
  )


def on_todays_generator(
    config: ml_collections.ConfigDict,
) -> tuple[ml_collections.ConfigDict, Optional[str]]:
  """`config` on the synthetic worlds this code makes, and a note saying so
  where the row's were of another generator version (None where they were
  the same, or the row used L5 scenes): the older worlds cannot be made
  again, so the rerun runs on today's and its numbers are expected to differ.
  """
  if config.data.source != "synthetic":
    return config, None
  then, now = (
      int(config.data.synthetic_generator_version),
      provision.code_generator_version(),
  )
  if then == now:
    return config, None
  config = config_overrides.apply_overrides(
      config, {config_identity.GENERATOR_FIELD: now}, where="rerun"
  )
  return config, (
      f"row made on synthetic worlds of generator version {then}, this code "
      f"makes version {now} only: rerun on version {now}'s, so its numbers "
      "are expected to differ"
  )


def recorded_commit(row_path: str, cell: str) -> Optional[str]:
  """The commit of the first part that made rows of `cell`, from the
  parts.csv of the sweep folder above the row's results/ folder (None where
  there is none or no line names the cell)."""
  path = os.path.join(
      os.path.dirname(os.path.dirname(os.path.abspath(row_path))),
      study.PARTS_LOG,
  )
  if not os.path.isfile(path):
    return None
  with open(path, newline="") as f:
    for entry in csv.DictReader(f):
      if (
          cell in entry.get("cells", "").split()
          and entry.get("runs_made") != "0"
      ):
        return entry.get("commit") or None
  return None


def provenance_notes(
    row: Mapping,
    commit_then: Optional[str],
    commit_now: str,
    environment_now: Mapping,
    config_hash_now: str,
) -> list[str]:
  """Why a rerun may differ from the row: each way the code or software
  that made the row is not today's (empty when nothing is known to differ)."""
  notes = []
  edition = results.row_edition(row)
  if edition != results.EDITION:
    notes.append(
        f"row made by edition {edition} of the code, this is edition "
        f"{results.EDITION}: its numbers are expected to differ"
    )
  if config_hash_now != row.get("config_hash"):
    notes.append(
        f"the row's config hashes as {config_hash_now} today, recorded "
        f"{row.get('config_hash')} (the identity rules changed since)"
    )
  if commit_then is None:
    notes.append("no code commit recorded for the row (no parts.csv line)")
  elif commit_then != commit_now:
    notes.append(f"row made by commit {commit_then}, now {commit_now}")
  recorded = row.get("environment")
  if not recorded:
    notes.append(
        "the row records no package versions (made before rows carried them)"
    )
    return notes
  if recorded.get("constraints_sha256") != environment_now.get(
      "constraints_sha256"
  ):
    notes.append("constraints.txt differs from the one the row was made with")
  if recorded.get("python") != environment_now.get("python"):
    notes.append(
        f"python {recorded.get('python')} then, "
        f"{environment_now.get('python')} now"
    )
  then, now = recorded.get("packages", {}), environment_now.get("packages", {})
  for name in sorted(set(then) | set(now)):
    if then.get(name) != now.get(name):
      notes.append(f"{name} {then.get(name)} then, {now.get(name)} now")
  cpu_then, cpu_now = recorded.get("cpu"), environment_now.get("cpu")
  if cpu_then is None:
    # Measured: the second edition's five 20 m / 360 deg base models, trained
    # again from the same config, code and pins on another machine, moved val
    # ADE by -0.055 to +0.037 m per seed (results/second_edition/RUN.md).
    notes.append(
        "the row records no CPU (made before rows carried it): "
        f"{CPU_REASON}, so on another CPU model a training can {CPU_DRIFT}"
    )
  elif cpu_now is not None and cpu_then != cpu_now:
    notes.append(
        f"made on {run_environment.describe_cpu(cpu_then)}, now "
        f"{run_environment.describe_cpu(cpu_now)}: {CPU_REASON}, so a "
        f"training can {CPU_DRIFT}"
    )
  return notes


def _number(value) -> Optional[float]:
  """A metric as a float (None for a missing or non-numeric value)."""
  if isinstance(value, bool) or not isinstance(value, (int, float)):
    return None
  return float(value)


def _close(a: float, b: float, rtol: float, atol: float) -> bool:
  if math.isnan(a) or math.isnan(b):
    return math.isnan(a) and math.isnan(b)
  if math.isinf(a) or math.isinf(b):
    return a == b
  return abs(b - a) <= atol + rtol * abs(a)


def compare_metrics(
    recorded: Mapping,
    rerun: Mapping,
    rtol: float = DEFAULT_RTOL,
    atol: float = DEFAULT_ATOL,
) -> list[MetricComparison]:
  """Each metric of either side, sorted by name: within tolerance when
  |rerun - recorded| <= atol + rtol * |recorded| (NaN matches NaN; equal
  non-numbers match), differs otherwise or where one side lacks it; the
  `WALL_TIME_METRICS` are not judged."""
  found = []
  for name in sorted(set(recorded) | set(rerun)):
    then, now = recorded.get(name), rerun.get(name)
    a, b = _number(then), _number(now)
    difference = b - a if a is not None and b is not None else None
    if name in WALL_TIME_METRICS:
      verdict = NOT_JUDGED
    elif name not in recorded or name not in rerun:
      verdict = DIFFERS
    elif a is not None and b is not None:
      verdict = WITHIN if _close(a, b, rtol, atol) else DIFFERS
    else:
      verdict = WITHIN if then == now else DIFFERS
    found.append(MetricComparison(name, then, now, difference, verdict))
  return found


def rerun(row: Mapping, workdir: str, data_root: Optional[str] = None) -> dict:
  """Runs the row's (cell, seed) from its recorded config in `workdir` (a
  scratch folder: nothing is reused from the row's own sweep) and returns
  the new row."""
  config, _ = on_todays_generator(row_config(row, data_root))
  run = plan.Run(cell=row["cell"], seed=int(row["seed"]), config=config)
  return runner.execute(run, workdir, row.get("sweep") or "rerun")


def _text(value) -> str:
  number = _number(value)
  if number is None:
    return "-" if value is None else str(value)
  return f"{number:.6g}"


def format_report(
    comparisons: list[MetricComparison], notes: list[str], run_name: str
) -> str:
  """The comparison as a table, a count of differing metrics, and the notes."""
  lines = [
      f"rerun of {run_name}",
      f"{'metric':44s} {'recorded':>13s} {'rerun':>13s} {'difference':>12s}"
      "  verdict",
  ]
  for c in comparisons:
    difference = "" if c.difference is None else f"{c.difference:+.3g}"
    lines.append(
        f"{c.name:44s} {_text(c.recorded):>13s} {_text(c.rerun):>13s} "
        f"{difference:>12s}  {c.verdict}"
    )
  differing = [c.name for c in comparisons if c.verdict == DIFFERS]
  judged = sum(c.verdict != NOT_JUDGED for c in comparisons)
  lines.append(
      f"{judged - len(differing)} of {judged} metrics within tolerance"
  )
  if notes:
    lines.append("the row was not made by today's code and software:")
    lines.extend(f"  - {note}" for note in notes)
    if differing:
      lines.append("  so the differences above are expected, not a failure")
  elif differing:
    lines.append(
        "same code and software, yet metrics differ: the rerun does not "
        "reproduce the row"
    )
  return "\n".join(lines)


def check_row(
    row_path: str,
    workdir: str,
    *,
    data_root: Optional[str] = None,
    rtol: float = DEFAULT_RTOL,
    atol: float = DEFAULT_ATOL,
    repository: str = ".",
) -> tuple[list[MetricComparison], list[str], dict]:
  """Reruns the row at `row_path` in `workdir`; returns (comparisons,
  provenance notes, the rerun's row). Rows failing
  `results.integrity_problems` are refused (ValueError)."""
  with open(row_path) as f:
    row = json.load(f)
  problems = results.integrity_problems(row, os.path.basename(row_path))
  if problems:
    raise ValueError("; ".join(problems))
  config = row_config(row, data_root)
  config_hash_now = config_identity.config_hash(config)
  _, generator_note = on_todays_generator(config)
  notes = ([generator_note] if generator_note else []) + provenance_notes(
      row,
      recorded_commit(row_path, row["cell"]),
      study.source_commit(repository),
      run_environment.environment(),
      config_hash_now,
  )
  new = rerun(row, workdir, data_root)
  return compare_metrics(row["metrics"], new["metrics"], rtol, atol), notes, new
