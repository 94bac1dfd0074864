"""Running a sweep: each run = data -> train -> (fine-tune) -> evaluate -> one row.

Layout of a sweep workdir (see also `results`):

  sweep.json                          the sweep config as given
  runs/train_<key>/                   one base training run per training key
      config.json, metrics.jsonl, checkpoints/     (`avplan_jax.train.loop`)
      eval_<key>/metrics.json ...                  (`avplan_jax.workflows.evaluate`)
      finetune_<key>/                 its fine-tuning runs, same layout
  results/<cell>__seed<k>.json        one row per finished run, with the config
                                      that made it and its hash
  results/superseded/<cell>__seed<k>__<hash>.json   rows of earlier configs
  summary.csv, summary.json, report.md, figures/

Everything is resumable: a row made by exactly the run's resolved config is
skipped (a row of any other config is set aside and the run made again), a trained or fine-tuned model
whose checkpoints reached the end is not trained again, an interrupted training
resumes from its newest checkpoint, and an evaluation whose metrics exist is
reused. Rows are written atomically, so a crash never leaves half a row.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import threading
import time
from typing import Optional, Sequence

import ml_collections
import tqdm

from avplan_jax import config_identity
from avplan_jax.evaluation import report
from avplan_jax.workflows import provision
from avplan_jax.workflows import run_environment
from avplan_jax.workflows import evaluate as eval_run
from avplan_jax.sweeps import findings
from avplan_jax.sweeps import plan
from avplan_jax.sweeps import results
from avplan_jax.train import host_devices
from avplan_jax.train import loop as train_loop

# results/superseded/<run>__<config hash>.json: rows of a run made by another
# config than the sweep's latest one, kept (not reused) and restored when that
# config is run again.
SUPERSEDED_FOLDER = "superseded"


@dataclasses.dataclass(frozen=True)
class RunDirs:
  train: str
  finetune: Optional[str]


def run_dirs(
    workdir: str,
    config: ml_collections.ConfigDict,
    models_dir: Optional[str] = None,
) -> RunDirs:
  """Where a run's base training and fine-tuning live (shared between cells).

  `models_dir`: the folder of trained models (default WORKDIR/runs); sweeps
  that give one folder share every model whose training key they share.
  """
  models = models_dir or os.path.join(workdir, "runs")
  train = os.path.join(models, f"train_{plan.training_key(config)}")
  finetune = (
      os.path.join(train, f"finetune_{plan.finetune_key(config)}")
      if config.finetune.enabled
      else None
  )
  return RunDirs(train=train, finetune=finetune)


def _eval_overrides(config) -> dict:
  """The evaluation fields of the cell, applied over the trained run's config."""
  return {f"eval.{k}": v for k, v in config.eval.to_dict().items()}


def _evaluate(model_dir: str, config) -> dict:
  """Evaluates the latest checkpoint of model_dir, reusing a finished result."""
  overrides = _eval_overrides(config)
  # The key of the settings as their identity sees them (no neutral fields),
  # so evaluations made before a field was added are still found.
  identity = config_identity.canonical(
      {"eval": config.eval.to_dict(), "data": config.data.to_dict()}
  )
  key = config_identity.stable_hash(
      [{f"eval.{k}": v for k, v in identity["eval"].items()}, identity["data"]]
  )
  output_dir = os.path.join(model_dir, f"eval_{key}")
  done = os.path.join(output_dir, "done.json")
  if os.path.exists(done):
    with open(done) as f:
      return json.load(f)
  metrics = eval_run.evaluate_checkpoint(
      model_dir, output_dir=output_dir, overrides=overrides
  )
  report.write_json(metrics, done)
  return metrics


def flat_metrics(evaluation: dict) -> dict:
  """The row's flat numbers from an `evaluate_checkpoint` result."""
  flat = {}
  if "open_loop" in evaluation:
    o = evaluation["open_loop"]
    flat.update(ade=o["ade"], fde=o["fde"], num_samples=o["num_samples"])
  if "closed_loop" in evaluation:
    c = evaluation["closed_loop"]
    flat.update(
        {
            k: v
            for k, v in c.items()
            if isinstance(v, (int, float)) and not isinstance(v, bool)
        }
    )
  return flat


def per_scene_sums(evaluation: dict) -> dict | None:
  """The row's per-scene sums and counts ({"open_loop": ..., "closed_loop": ...}:
  every evaluated part that has them), which the sweep's intervals resample;
  None if none."""
  parts = {
      part: value["per_scene"]
      for part, value in evaluation.items()
      if isinstance(value, dict) and "per_scene" in value
  }
  return parts or None


# Per model folder: the wall seconds its training phase took over every
# sitting, so a run resumed in a later sitting reports them all (before, its
# row counted only the sitting that completed it).
SITTINGS_FILE = "train_seconds.json"


def _seconds_so_far(model_dir: str) -> float:
  """The wall seconds earlier sittings spent on the folder's phase (0 for a
  new folder, or one made before the file existed)."""
  path = os.path.join(model_dir, SITTINGS_FILE)
  if not os.path.exists(path):
    return 0.0
  try:
    with open(path) as f:
      return float(json.load(f)["seconds"])
  except (ValueError, KeyError, TypeError) as e:
    raise ValueError(
        f"{path}: not a training-seconds record ({e}); remove it to count "
        "this sitting's seconds only"
    ) from e


# How often a phase in progress rewrites its seconds so far. A sitting killed
# outright (SIGKILL at a session's end, a lost machine) runs no `finally`; it
# then loses at most this much of its count, not the whole sitting's.
HEARTBEAT_SECONDS = 60.0


def _timed_over_sittings(
    model_dir: str, work, heartbeat_s: float = HEARTBEAT_SECONDS
) -> float:
  """Runs `work()`; returns the wall seconds of this and earlier sittings.

  The running total is rewritten every `heartbeat_s` while `work` runs (once
  `model_dir` exists) and once more when it stops, on an interrupt or an
  error too, so the next sitting's resume adds to it.
  """
  earlier = _seconds_so_far(model_dir)
  start = time.time()
  path = os.path.join(model_dir, SITTINGS_FILE)

  def record(now: float) -> float:
    total = earlier + now - start
    if os.path.isdir(model_dir):
      report.write_json({"seconds": total}, path)
    return total

  stopped = threading.Event()

  def heartbeat():
    while not stopped.wait(heartbeat_s):
      record(time.time())

  beating = threading.Thread(
      target=heartbeat, name="train-seconds-heartbeat", daemon=True
  )
  beating.start()
  try:
    work()
  finally:
    stopped.set()
    beating.join()  # its write must not land after the final one
    total = record(time.time())
  return total


def _train(config, train_dir: str) -> float:
  """Trains (or resumes, or finds finished) the base model; returns the wall
  seconds of every sitting spent on it."""

  def work():
    batches = provision.training_batches(config)
    train_loop.train_and_evaluate(config, train_dir, batches)

  return _timed_over_sittings(train_dir, work)


def _finetune(config, dirs: RunDirs) -> float:
  """Fine-tunes (or resumes) the base model; returns the wall seconds of
  every sitting spent on it."""

  def work():
    batches = provision.training_batches(config, finetune=True)
    train_loop.finetune(config, dirs.finetune, dirs.train, batches)

  return _timed_over_sittings(dirs.finetune, work)


def trained_budget(model_dir: str, phase: str) -> tuple[int, float] | None:
  """(SGD steps, epochs) a training phase ("train", "finetune") of a model
  dir ended at: its last record in metrics.jsonl (`train_loop`), which logs
  the epoch as steps / steps per epoch; None without one."""
  path = os.path.join(model_dir, train_loop.METRICS_FILE)
  if not os.path.exists(path):
    return None
  last = None
  with open(path) as f:
    for line in f:
      line = line.strip()
      if line:
        record = json.loads(line)
        if record.get("phase") == phase and "epoch" in record:
          last = record
  if last is None:
    return None
  return int(last["step"]), float(last["epoch"])


def _training_hours(config, finetune: bool) -> float:
  """Hours of driving the (fine-tuning) set holds."""
  return provision.source_hours(
      provision.scene_source(config, "train", finetune=finetune)
  )


def row_differences(row: dict, run: plan.Run) -> list:
  """(field, row's value, run's value) of every config field that differs
  between a result row and the run, led by ("edition", row's, today's) when
  earlier code made the row: the row is the run's only if there is none.
  """
  edition = results.row_edition(row)
  stale = (
      [("edition", edition, results.EDITION)]
      if edition != results.EDITION
      else []
  )
  made_by = row.get("config")
  if not isinstance(made_by, dict):
    return stale + [("config", config_identity.MISSING, "the run's config")]
  return stale + config_identity.differences(made_by, run.config)


def superseded_path(workdir: str, run: plan.Run, config_hash: str) -> str:
  """Where a row of `run` made by the config of `config_hash` is kept aside."""
  return os.path.join(
      workdir, "results", SUPERSEDED_FOLDER, f"{run.name}__{config_hash}.json"
  )


def finished_row(workdir: str, run: plan.Run) -> Optional[dict]:
  """The run's result row if one made by exactly its config exists (in
  results/, or set aside earlier in results/superseded/), else None."""
  for path in (
      results.result_path(workdir, run.name),
      superseded_path(workdir, run, run.config_hash),
  ):
    if os.path.exists(path):
      with open(path) as f:
        row = json.load(f)
      if not row_differences(row, run):
        return row
  return None


def set_aside_stale_row(workdir: str, run: plan.Run) -> Optional[str]:
  """Moves the run's row to results/superseded/ if another config made it, so
  that no summary, report or figure mixes it with this config's rows.

  Returns:
    A line naming the row and the fields that differ, or None if the row is
    absent or the run's own.
  """
  path = results.result_path(workdir, run.name)
  if not os.path.exists(path):
    return None
  with open(path) as f:
    row = json.load(f)
  found = row_differences(row, run)
  if not found:
    return None
  key = config_identity.config_hash(row.get("config") or {})
  edition = results.row_edition(row)
  if edition != results.EDITION:  # kept apart from today's row of its config
    key = f"{key}__edition{edition}"
  aside = superseded_path(workdir, run, key)
  os.makedirs(os.path.dirname(aside), exist_ok=True)
  os.replace(path, aside)
  return (
      f"{os.path.relpath(path, workdir)} was made by another config or "
      "edition ("
      + config_identity.describe_differences(found, "row", "now")
      + f"); moved to {os.path.relpath(aside, workdir)}"
  )


def sweep_edition(sweep_config: ml_collections.ConfigDict) -> int:
  """The criteria edition of a sweep (`sweep.criteria_edition`); a sweep
  config saved before the field existed is edition 1's."""
  return findings.check_edition(
      int(sweep_config.sweep.get("criteria_edition", findings.FIRST_EDITION))
  )


def execute(
    run: plan.Run,
    workdir: str,
    sweep_name: str,
    models_dir: Optional[str] = None,
    criteria_edition: int = findings.CRITERIA_EDITION,
) -> dict:
  """Runs one (cell, seed) to its result row (skipping work already done).

  A row is reused only if exactly this run's config made it; a row of another
  config is set aside (`set_aside_stale_row`) and the run is made again (its
  trained models and evaluations are reused where their own keys match).
  `models_dir`: as in `run_dirs`. `criteria_edition`: the sweep's
  (`sweep_edition`), written into the row (`findings.ROW_EDITION_FIELD`) so
  that its reports judge it by that edition; a reused row of another edition
  takes this one (its numbers are the same, the sweep it belongs to is this).
  A new row also records the software that made it (`environment`:
  `run_environment.environment`) and the devices it ran on (its `devices`:
  `run_environment.device_layout`).
  """
  path = results.result_path(workdir, run.name)
  set_aside_stale_row(
      workdir, run
  )  # results/ now holds this config's row or none
  row = finished_row(workdir, run)
  if row is not None:
    edition_of_row = row.get(findings.ROW_EDITION_FIELD, findings.FIRST_EDITION)
    if edition_of_row != criteria_edition:
      row[findings.ROW_EDITION_FIELD] = criteria_edition
      report.write_json(row, path)
    elif not os.path.exists(path):  # found among the superseded rows
      report.write_json(row, path)
    return row
  config = run.config
  dirs = run_dirs(workdir, config, models_dir)
  train_seconds = _train(config, dirs.train)
  before = None
  final_dir = dirs.train
  finetune_hours = 0.0
  if dirs.finetune:
    before = _evaluate(dirs.train, config)
    train_seconds += _finetune(config, dirs)
    final_dir = dirs.finetune
    finetune_hours = _training_hours(config, finetune=True)
  evaluation = _evaluate(final_dir, config)
  metrics = flat_metrics(evaluation)
  metrics.update(
      train_hours=_training_hours(config, finetune=False),
      finetune_hours=finetune_hours,
      train_seconds=train_seconds,
      train_steps=evaluation.get("step"),
  )
  # The training budget of each phase as it ran (train_steps above is the
  # final model's, the fine-tuning's own steps for a fine-tuned row).
  base = trained_budget(dirs.train, "train")
  tuned = trained_budget(dirs.finetune, "finetune") if dirs.finetune else None
  metrics.update(
      base_train_steps=base[0] if base else None,
      train_epochs=base[1] if base else None,
      finetune_steps=tuned[0] if tuned else 0,
      finetune_epochs=tuned[1] if tuned else 0.0,
  )
  row = {
      "cell": run.cell,
      "seed": run.seed,
      "run": run.name,
      "sweep": sweep_name,
      "edition": results.EDITION,
      "config": config_identity.as_json(config),
      "config_hash": run.config_hash,
      "metrics": metrics,
      "metrics_before_finetune": flat_metrics(before) if before else None,
      "per_scene": per_scene_sums(evaluation),
      "per_scene_before_finetune": per_scene_sums(before) if before else None,
      "curves": {
          "step_error": evaluation.get("open_loop", {}).get("step_error")
      },
      "influence": evaluation.get("influence"),
      # Relative to the sweep workdir: a published row names no folder of
      # the machine that made it.
      "model_dir": os.path.relpath(final_dir, workdir),
      findings.ROW_EDITION_FIELD: criteria_edition,
      "environment": {
          **run_environment.environment(),
          "devices": run_environment.device_layout(),
      },
  }
  report.write_json(row, path)
  return row


def select_runs(
    runs: Sequence[plan.Run],
    cells: Sequence[str] = (),
    seeds: Sequence[int] = (),
) -> list[plan.Run]:
  """The runs of the named cells / seeds (all when empty); unknown names fail."""
  known = {r.cell for r in runs}
  unknown = [c for c in cells if c not in known]
  if unknown:
    raise ValueError(f"unknown cells {unknown}; the sweep has {sorted(known)}")
  return [
      r
      for r in runs
      if (not cells or r.cell in cells) and (not seeds or r.seed in seeds)
  ]


def other_config_row(workdir: str, run: plan.Run) -> Optional[list]:
  """`row_differences` of the row in the run's place in results/ when
  another config (or edition) made it; None when there is no row there, or
  when it is the run's own."""
  path = results.result_path(workdir, run.name)
  if not os.path.exists(path):
    return None
  with open(path) as f:
    return row_differences(json.load(f), run) or None


def _state(run: plan.Run, workdir: str) -> tuple[str, str]:
  """("done" | "todo" | "redo", why): "redo" when the row on disk was made by
  another config, why naming the fields that differ."""
  if finished_row(workdir, run) is not None:
    return "done", ""
  found = other_config_row(workdir, run)
  if found is None:
    return "todo", ""
  return "redo", (
      "  (row made by another config or edition: "
      + config_identity.describe_differences(found, "row", "now", 3)
      + ")"
  )


def describe_runs(
    runs: Sequence[plan.Run], workdir: str, models_dir: Optional[str] = None
) -> str:
  """One line per run: name, state (done/todo/redo), training key, fine-tuning."""
  lines = []
  for r in runs:
    dirs = run_dirs(workdir, r.config, models_dir)
    state, why = _state(r, workdir)
    lines.append(
        f"{r.name:45s} {state:4s} {os.path.basename(dirs.train)}"
        + (" +finetune" if dirs.finetune else "")
        + why
    )
  return "\n".join(lines)


SUMMARY_WIDTH = 100  # characters per line of `summary_table`
SUMMARY_CELL_WIDTH = 40  # a longer cell name takes a line of its own


def _summary_columns(summary: list[dict]) -> tuple[tuple[str, str], ...]:
  """(metric key, title) of the metrics `summary_table` shows."""
  columns = (
      ("ade", "ADE [m]"),
      ("fde", "FDE [m]"),
      ("collision_rate", "collisions/scene step"),
      ("collision_rate_per_simulated_step", "collisions/sim. step"),
      ("off_reference_rate", "off-ref/scene step"),
  )
  # Reactive-agent figures, when the sweep evaluated them.
  if any("reactive_collision_rate_mean" in entry for entry in summary):
    columns += (
        ("reactive_collision_rate", "reactive coll./scene step"),
        ("passive_rear_collision_share", "passive rear share"),
    )
  return columns


def _mean_and_interval(entry: dict, key: str) -> tuple[str, str]:
  """("mean", "[low, high]") texts of a metric of a summary entry."""
  mean = entry.get(f"{key}_mean", math.nan)
  low = entry.get(f"{key}_low", math.nan)
  high = entry.get(f"{key}_high", math.nan)
  if not math.isfinite(mean):
    return "n/a", ""
  if math.isfinite(low) and math.isfinite(high):
    return f"{mean:.4f}", f"[{low:.4f}, {high:.4f}]"
  return f"{mean:.4f}", "(no interval)"


def summary_table(summary: list[dict]) -> str:
  """A plain-text table of the main metrics per cell: mean and 95 % interval.

  One block per metric (its title, then a row per cell), so that it fits a
  terminal of `SUMMARY_WIDTH` columns however many metrics there are.
  """
  cell_width = min(
      SUMMARY_CELL_WIDTH, max([len("cell")] + [len(e["cell"]) for e in summary])
  )
  lines = []
  for key, title in _summary_columns(summary):
    if lines:
      lines.append("")
    head = (
        f"  {'cell':{cell_width}s} {'seeds':>5s} {'mean':>10s}  95 % interval"
    )
    lines += [title, head, "  " + "-" * (len(head) - 2)]
    for entry in summary:
      mean, interval = _mean_and_interval(entry, key)
      name = entry["cell"]
      if len(name) > cell_width:
        lines.append(f"  {name}")
        name = ""
      row = (
          f"  {name:{cell_width}s} {entry['seeds']:5d} {mean:>10s}  {interval}"
      )
      lines.append(row.rstrip())
  return "\n".join(lines)


def run_sweep(
    sweep_config: ml_collections.ConfigDict,
    workdir: str,
    cells: Sequence[str] = (),
    seeds: Sequence[int] = (),
    dry_run: bool = False,
    write_report: bool = True,
    models_dir: Optional[str] = None,
) -> list[dict]:
  """Runs (or lists, with dry_run) the selected runs, then summarises the sweep.

  `models_dir`: as in `run_dirs`. Returns the summary entries (one per cell
  with finished runs).
  """
  workdir = os.path.abspath(workdir)
  edition = sweep_edition(sweep_config)  # an unknown edition fails here
  every_run = plan.expand(sweep_config)
  runs = select_runs(every_run, cells, seeds)
  if dry_run:
    print(describe_runs(runs, workdir, models_dir))
    return []
  os.makedirs(workdir, exist_ok=True)
  report.write_json(
      json.loads(sweep_config.to_json_best_effort()),
      os.path.join(workdir, "sweep.json"),
  )
  # Every run of the sweep, selected or not: the summary and report below read
  # results/, which must hold this config's rows only.
  for run in every_run:
    moved = set_aside_stale_row(workdir, run)
    if moved:
      tqdm.tqdm.write(f"[sweep] {moved}")
  if runs:  # before any JAX operation of the runs starts the backend
    host_devices.request(
        host_devices.shared_count(r.config.train.host_devices for r in runs)
    )
  # A line per run instead of a sweep-level bar: the run's own bars (data,
  # training, evaluation) would nest under it, and nested bars leave cursor-up
  # escape codes and half-erased lines in a log file.
  for number, run in enumerate(runs, 1):
    tqdm.tqdm.write(f"[sweep] run {number}/{len(runs)}: {run.name}")
    execute(
        run,
        workdir,
        sweep_config.sweep.name,
        models_dir,
        edition,
    )
  return gather(sweep_config, workdir, write_report)


def gather(
    sweep_config: ml_collections.ConfigDict,
    workdir: str,
    write_report: bool = True,
) -> list[dict]:
  """Summarises the rows in workdir/results/ (and writes the report and
  figures); runs nothing. Rows of other configs are set aside first.

  What `run_sweep` does after its runs, and what a cluster sweep does once
  its jobs have written their rows. Returns the summary entries.
  """
  workdir = os.path.abspath(workdir)
  for run in plan.expand(sweep_config):
    moved = set_aside_stale_row(workdir, run)
    if moved:
      tqdm.tqdm.write(f"[sweep] {moved}")
  rows = results.read_rows(workdir)
  summary = results.summarise(rows)
  results.write_summary(workdir, summary)
  if write_report and rows:
    # matplotlib only when reporting.
    from avplan_jax.workflows import sweep_report  # pylint: disable=g-import-not-at-top

    sweep_report.write_report(workdir)
  return summary
