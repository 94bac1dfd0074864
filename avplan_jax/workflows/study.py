"""Running the whole study in parts, across sessions, into a committed results/.

The study (all six experiments, 3 seeds) takes longer than one sitting on a CPU
machine, so it runs as an ordered list of `Part`s (one sweep's cells each,
`sweeps/parts.py`), each made by the ordinary sweep runner in a scratch
workdir. Around every part:

  before: result rows already published under results/<name>/results/ are copied
          into the scratch workdir, so the runner skips every run whose row was
          made by exactly its config (a row of other settings is redone, as
          always: `runner.execute`), and a run whose exact config another
          sweep already published borrows that row (`borrow_identical_rows`);
  after:  the workdir's rows, summary and report are published back to
          results/<name>/, and one line (cells, commit, machine, wall time) is
          appended to results/<name>/parts.csv.

Published rows are the durable state: a killed sitting loses at most the part
in flight, and the next sitting (even on another machine, from a clean clone)
picks up where the committed rows end. Trained models stay in the scratch
workdir; a fine-tuned cell therefore runs in the same part as its base cell.
"""

from __future__ import annotations

import contextlib
import csv
import datetime
import json
import os
import platform
import shutil
import subprocess
import tempfile
import time
from typing import Callable, Optional, Sequence


from avplan_jax.evaluation import report
from avplan_jax.sweeps import parts as parts_lib
from avplan_jax.sweeps import plan
from avplan_jax.sweeps import results
from avplan_jax.workflows import run_environment
from avplan_jax.workflows import study_findings
from avplan_jax.workflows import sweep_runner as runner

# Files of a sweep workdir that are published beside its rows.
PUBLISHED_FILES = ("summary.csv", "summary.json", "report.md")
PUBLISHED_FOLDERS = ("figures",)
PARTS_LOG = "parts.csv"
PARTS_LOG_FIELDS = (
    "part",
    "cells",
    "runs_made",
    "commit",
    "machine",
    "started_utc",
    "wall_s",
)


def part_runs(part: parts_lib.Part) -> list[plan.Run]:
  """The (cell, seed) runs of a part's steps; unknown cell names fail."""
  return [
      run
      for step in part.steps
      for run in runner.select_runs(plan.expand(step.sweep_config), step.cells)
  ]


def pending_runs(part: parts_lib.Part, workdir: str) -> list[plan.Run]:
  """Runs of the part without a row made by exactly their config in workdir."""
  return [
      run
      for run in part_runs(part)
      if runner.finished_row(workdir, run) is None
  ]


def pick_up_rows(published: str, workdir: str) -> int:
  """Copies published rows absent from workdir/results/ into it; returns how many.

  Rows already in the workdir are left alone (they are at least as new), and a
  published row of other settings is copied too: the runner sets it aside and
  redoes the run, so it is never reused.
  """
  source = os.path.join(published, "results")
  if not os.path.isdir(source):
    return 0
  target = os.path.join(workdir, "results")
  os.makedirs(target, exist_ok=True)
  copied = 0
  for name in sorted(os.listdir(source)):
    if name.endswith(".json") and not os.path.exists(
        os.path.join(target, name)
    ):
      shutil.copy2(os.path.join(source, name), os.path.join(target, name))
      copied += 1
  return copied


def borrow_identical_rows(
    results_root: str, part: parts_lib.Part, workdir: str
) -> list[str]:
  """Gives pending runs of `part` the published row of another sweep's run of
  exactly their config; returns "<sweep>/<run> -> <run>" per row borrowed.

  Sweeps share cells under other names (the geometric sweep's IoU 1 / 0 deg
  and quantity's 1x AV-grade are the grid's full range / 360 deg, hash for
  hash), and the same config computes the same row, so it is copied instead of
  run again. The copy keeps its numbers, takes this run's cell, run and sweep
  names, and says where it came from in `copied_from`.
  """
  pending = {
      run.config_hash: (run, step.sweep_config.sweep.name)
      for step in part.steps
      for run in runner.select_runs(plan.expand(step.sweep_config), step.cells)
      if not os.path.exists(results.result_path(workdir, run.name))
  }
  if not pending or not os.path.isdir(results_root):
    return []
  borrowed = []
  for sweep in sorted(os.listdir(results_root)):
    rows_dir = os.path.join(results_root, sweep, "results")
    if sweep == part.name or not os.path.isdir(rows_dir):
      continue
    for name in sorted(os.listdir(rows_dir)):
      if not name.endswith(".json"):
        continue
      with open(os.path.join(rows_dir, name)) as f:
        row = json.load(f)
      run, sweep_name = pending.get(row.get("config_hash"), (None, None))
      if run is None or runner.row_differences(row, run):
        continue
      source = f"{sweep}/{row.get('run')}"
      row.update(
          cell=run.cell,
          run=run.name,
          sweep=sweep_name,
          copied_from=row.get("copied_from") or source,
      )
      report.write_json(row, results.result_path(workdir, run.name))
      borrowed.append(f"{source} -> {run.name}")
      del pending[run.config_hash]
  return borrowed


def take_published_rows(
    part: parts_lib.Part,
    scratch: str,
    results_root: str,
    say: Callable[[str], None] = print,
) -> list[str]:
  """Before a part runs (here or as cluster jobs): its published rows into
  the scratch workdir (`pick_up_rows`), and rows of identical runs other
  sweeps published (`borrow_identical_rows`). Returns the borrowed lines."""
  picked = pick_up_rows(os.path.join(results_root, part.name), scratch)
  if picked:
    say(f"[study] {part.name}: picked up {picked} published rows")
  borrowed = borrow_identical_rows(results_root, part, scratch)
  for line in borrowed:
    say(f"[study] {part.name}: same config, row copied: {line}")
  return borrowed


def publish(workdir: str, published: str) -> None:
  """Copies the workdir's rows, summary, report and figures to `published`.

  Only results/*.json (this config's rows; the runner keeps superseded ones in
  a subfolder) travel, each replaced atomically, so a crash mid-copy leaves
  every published row whole.
  """
  rows_from = os.path.join(workdir, "results")
  rows_to = os.path.join(published, "results")
  os.makedirs(rows_to, exist_ok=True)
  if os.path.isdir(rows_from):
    for name in sorted(os.listdir(rows_from)):
      if name.endswith(".json"):
        tmp = os.path.join(rows_to, f".{name}.tmp")
        shutil.copy2(os.path.join(rows_from, name), tmp)
        os.replace(tmp, os.path.join(rows_to, name))
  for name in PUBLISHED_FILES:
    if os.path.exists(os.path.join(workdir, name)):
      shutil.copy2(os.path.join(workdir, name), os.path.join(published, name))
  for name in PUBLISHED_FOLDERS:
    if os.path.isdir(os.path.join(workdir, name)):
      shutil.copytree(
          os.path.join(workdir, name),
          os.path.join(published, name),
          dirs_exist_ok=True,
      )


def rewrite_published(
    results_root: str, names: Sequence[str] | None = None
) -> list[str]:
  """Rewrites published sweeps' summaries, reports and figures from their
  rows, with this code; nothing is trained or evaluated.

  The rows are the data; summaries and reports are views of them, so a change
  to how they are computed (an interval, a check) reaches sweeps whose parts
  are all done. `names`: the sweeps (folders of `results_root`) to rewrite;
  None = every folder with rows. Returns the report paths.
  """
  # matplotlib only when reporting (as the runner does).
  from avplan_jax.workflows import sweep_report  # pylint: disable=g-import-not-at-top

  written = []
  for name in sorted(os.listdir(results_root) if names is None else names):
    folder = os.path.join(results_root, name)
    rows = results.read_rows(folder) if os.path.isdir(folder) else []
    if not rows:
      continue
    results.write_summary(folder, results.summarise(rows))
    written.append(sweep_report.write_report(folder))
  return written


def source_commit(repository: str) -> str:
  """The git commit of the code that runs ("+dirty" with local changes).

  Changes under results/ do not count: the study itself writes them (and a
  sitting starts from the rows of the last one), while the code is what made
  the rows.
  """
  try:
    commit = subprocess.run(
        ["git", "rev-parse", "HEAD"],
        cwd=repository,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    dirty = subprocess.run(
        [
            "git",
            "status",
            "--porcelain",
            "--untracked-files=no",
            "--",
            ".",
            ":(exclude)results",
        ],
        cwd=repository,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
  except (OSError, subprocess.CalledProcessError):
    return "unknown"
  return commit + ("+dirty" if dirty else "")


def machine_description() -> str:
  """The machine (its CPU model and vector extensions included) and the
  numeric stack a part ran on, for parts.csv: the versions rows record
  (`run_environment.NUMERIC_PACKAGES`), since the config identity cannot,
  and the first 12 hex digits of constraints.txt's sha256."""
  environment = run_environment.environment()
  versions = [
      f"{package} {version or 'absent'}"
      for package, version in environment["packages"].items()
  ]
  sha = environment["constraints_sha256"]
  return (
      f"{platform.node()} {platform.machine()} {os.cpu_count()} cores, "
      f"{run_environment.describe_cpu(environment['cpu'])}, "
      f"python {environment['python']}, "
      + ", ".join(versions)
      + f", constraints {sha[:12] if sha else 'absent'}"
  )


def log_part(published: str, entry: dict) -> None:
  """Appends one row (`PARTS_LOG_FIELDS`) to published/parts.csv."""
  path = os.path.join(published, PARTS_LOG)
  new = not os.path.exists(path)
  os.makedirs(published, exist_ok=True)
  with open(path, "a", newline="") as f:
    writer = csv.DictWriter(f, fieldnames=PARTS_LOG_FIELDS)
    if new:
      writer.writeheader()
    writer.writerow({k: entry[k] for k in PARTS_LOG_FIELDS})


def run_study(
    parts: Sequence[parts_lib.Part],
    workdir: str,
    results_root: str,
    *,
    hours: float = float("inf"),
    repository: str = ".",
    dry_run: bool = False,
    run_sweep: Callable = runner.run_sweep,
    clock: Callable[[], float] = time.time,
    say: Callable[[str], None] = print,
    plan_parts: Optional[Sequence[parts_lib.Part]] = None,
    findings_page: Optional[Callable[[str], Optional[str]]] = None,
) -> list[parts_lib.Part]:
  """Runs the parts in order until all are done or `hours` have passed.

  A part starts only while the budget lasts (one in flight is finished, not
  cut), and parts whose rows are all published are skipped. With dry_run,
  lists each part as done or with its pending run count, runs nothing and
  writes nothing. `plan_parts`: the whole plan the findings page counts runs
  against (default `parts`; a plan cut to a budget runs fewer, and the page
  then says which runs are missing). `findings_page(results_root)`: writes
  the plan's findings page after each published part (default
  `write_findings_page` of the plan; the second edition's is its own).

  Returns:
    The parts still pending afterwards.
  """
  with contextlib.ExitStack() as cleanup:
    if dry_run:
      # A dry run counts on a throwaway copy of the workdir's rows, so listing
      # the study writes nothing: no workdir, no picked-up or borrowed rows.
      copy = cleanup.enter_context(
          tempfile.TemporaryDirectory(prefix="avplan_study_dry_run_")
      )
      for part in parts:
        pick_up_rows(
            os.path.join(workdir, part.name), os.path.join(copy, part.name)
        )
      workdir = copy
    start = clock()
    commit = source_commit(repository)
    remaining = []
    for index, part in enumerate(parts):
      published = os.path.join(results_root, part.name)
      scratch = os.path.join(workdir, part.name)
      borrowed = take_published_rows(part, scratch, results_root, say)
      pending = pending_runs(part, scratch)
      # A part whose rows were all borrowed still runs (in seconds: every run has
      # its row) to write and publish its summary, report and figures.
      if not pending and not (borrowed and not dry_run):
        say(f"[study] part {index} done   {part.label}")
        continue
      if pending and (dry_run or clock() - start >= hours * 3600):
        say(f"[study] part {index} todo   {part.label} ({len(pending)} runs)")
        remaining.append(part)
        continue
      say(f"[study] part {index} run    {part.label} ({len(pending)} runs)")
      started = clock()
      for step in part.steps:
        run_sweep(step.sweep_config, scratch, cells=step.cells)
      publish(scratch, published)
      log_part(
          published,
          {
              "part": index,
              "cells": " ".join(c for step in part.steps for c in step.cells),
              "runs_made": len(pending),
              "commit": commit,
              "machine": machine_description(),
              "started_utc": datetime.datetime.fromtimestamp(
                  started, datetime.timezone.utc
              ).strftime("%Y-%m-%dT%H:%M:%SZ"),
              "wall_s": round(clock() - started, 1),
          },
      )
      write_plan_findings(
          results_root,
          parts if plan_parts is None else plan_parts,
          findings_page,
      )
      if pending_runs(part, scratch):
        remaining.append(part)
    return remaining


def gather(
    parts: Sequence[parts_lib.Part],
    workdir: str,
    results_root: str,
    *,
    repository: str = ".",
    say: Callable[[str], None] = print,
    plan_parts: Optional[Sequence[parts_lib.Part]] = None,
    findings_page: Optional[Callable[[str], Optional[str]]] = None,
) -> list[str]:
  """Publishes every part whose runs all have their rows in the scratch
  workdir (made by cluster jobs), with its summary, report and parts.csv
  line, then the findings page (of `plan_parts`, or `findings_page`, as in
  `run_study`); runs nothing. Returns the parts' names that still miss rows
  (each also said)."""
  commit = source_commit(repository)
  incomplete = []
  for index, part in enumerate(parts):
    published = os.path.join(results_root, part.name)
    scratch = os.path.join(workdir, part.name)
    pending = pending_runs(part, scratch)
    if pending:
      say(f"[study] part {index} not gathered: {len(pending)} runs lack rows")
      incomplete.append(part.name)
      continue
    new = [
        run
        for run in part_runs(part)
        if runner.finished_row(published, run) is None
    ]
    if not new:
      continue
    for step in part.steps:
      runner.gather(step.sweep_config, scratch)
    publish(scratch, published)
    log_part(
        published,
        {
            "part": index,
            "cells": " ".join(c for step in part.steps for c in step.cells),
            "runs_made": len(new),
            "commit": commit,
            # Made by cluster jobs: their times are in WORKDIR/jobs/.
            "machine": "cluster jobs: " + machine_description(),
            "started_utc": "",
            "wall_s": "",
        },
    )
    say(f"[study] part {index} gathered {part.label} ({len(new)} new rows)")
  write_plan_findings(
      results_root, parts if plan_parts is None else plan_parts, findings_page
  )
  return incomplete


def planned_runs(parts: Sequence[parts_lib.Part]) -> dict[str, int]:
  """{published folder: runs the parts hold for it}."""
  planned = {}
  for part in parts:
    planned[part.name] = planned.get(part.name, 0) + len(part_runs(part))
  return planned


def write_findings_page(
    results_root: str, parts: Sequence[parts_lib.Part]
) -> str | None:
  """RESULTS/FINDINGS.md (`study_findings`) if `parts` are the study's (a
  plan holding every sweep the page reads); else nothing. Returns its path."""
  planned = planned_runs(parts)
  if not set(study_findings.source_sweeps()) <= set(planned):
    return None
  return study_findings.write_findings(results_root, planned)


def write_plan_findings(
    results_root: str,
    parts: Sequence[parts_lib.Part],
    findings_page: Optional[Callable[[str], Optional[str]]] = None,
) -> str | None:
  """`findings_page(results_root)` if given (a plan with a page of its own),
  else `write_findings_page(results_root, parts)`. Returns the page's path."""
  if findings_page is not None:
    return findings_page(results_root)
  return write_findings_page(results_root, parts)
