"""The learning-curve report of sweep workdirs: tables, figures, the rule's verdict.

`write_report(workdirs, out_dir)` reads the rows of a learning-curve sweep
(cells `{setting}_{hours}h_{steps}steps`, configs/sweeps/learning_curve.py)
from one workdir or several (e.g. one per step budget), groups them into
cells by setting, training hours (config data.train_hours) and step budget
(config train.max_steps), and writes OUT/learning_curve.md
and .json: a table per setting (val ADE with its 95 % interval where >= 2
seeds, closed-loop counts, the share of scenes not failed within 5 s and over
the whole scene, SGD steps, hours, epochs, train seconds), the figures
(OUT/figures/: ADE and closed-loop counts against steps and hours, a survival
panel per cell) and the verdict of the rule fixed before the curves ran
(`sweeps.learning_curve`): the step budget per size and the largest size whose
planned runs fit the time budget. A field a row lacks reads "n/a".
"""

from __future__ import annotations

import glob
import json
import math
import os
import re
from typing import NamedTuple, Sequence

import ml_collections
import numpy as np

from avplan_jax.evaluation import report
from avplan_jax.plots import learning_curve_plots
from avplan_jax.plots.learning_curve_plots import Line
from avplan_jax.sweeps import cost
from avplan_jax.sweeps import finetune_check
from avplan_jax.sweeps import intervals
from avplan_jax.sweeps import learning_curve
from avplan_jax.sweeps import plan
from avplan_jax.sweeps import results
from avplan_jax.sweeps import run_groups
from avplan_jax.sweeps import survival
from avplan_jax.sweeps.findings import fmt

CELL_NAME = re.compile(r"^(?P<setting>.+)_[0-9.]+h_[0-9]+steps$")
# The setting the step-budget rule reads (the issue: AV-grade val ADE).
RULE_SETTING = "av_grade"
# The budget for the whole second edition on the 2-core CPU class.
BUDGET_HOURS = 24.0
# Runs the second edition trains at the chosen size, until it is planned: the
# first edition's distinct models (issue 31: its 156 rows were 138 models).
PLANNED_RUNS = 138
# The completion goal (issue 31): at least half the scenes reach their end.
COMPLETION_GOAL = 0.5

COUNT_METRICS = (
    ("completed", "completed (of scenes)"),
    ("off_reference", "off reference (of scenes)"),
    ("collisions", "collisions (of scenes)"),
)


class Cell(NamedTuple):
  """The rows of one (setting, hours, step budget)."""

  setting: str
  hours: float
  steps: int
  rows: tuple[dict, ...]


def setting_of(row: dict) -> str:
  """The cell name without its "_{hours}h_{steps}steps" suffix (or all of it)."""
  match = CELL_NAME.match(str(row["cell"]))
  return match.group("setting") if match else str(row["cell"])


def step_budget_of(row: dict) -> int:
  """config train.max_steps where it caps training, else the steps trained."""
  cap = run_groups.config_value(row, "train.max_steps")
  if isinstance(cap, (int, float)) and cap > 0:
    return int(cap)
  steps = run_groups.metric_value(row, "train_steps")
  return int(steps) if math.isfinite(steps) else 0


def hours_of(row: dict) -> float:
  """config data.train_hours, else the row's measured training hours."""
  hours = run_groups.config_value(row, "data.train_hours")
  if isinstance(hours, (int, float)):
    return float(hours)
  return run_groups.metric_value(row, "train_hours")


def cells_of(rows: Sequence[dict]) -> list[Cell]:
  """Rows grouped into cells, sorted by setting (the rule's first), hours,
  steps; a fine-tuned row is left out (the curves are of base models)."""
  groups: dict[tuple[str, float, int], list[dict]] = {}
  for row in rows:
    if run_groups.config_value(row, "finetune.enabled"):
      continue
    key = (setting_of(row), hours_of(row), step_budget_of(row))
    groups.setdefault(key, []).append(row)
  order = sorted(groups, key=lambda k: (k[0] != RULE_SETTING, k))
  return [Cell(*key, tuple(groups[key])) for key in order]


def _metrics_records(path: str) -> list[dict]:
  if not os.path.exists(path):
    return []
  with open(path) as f:
    return [json.loads(line) for line in f if line.strip()]


def steps_per_epoch(row: dict, workdir: str = "") -> tuple[float, bool]:
  """(SGD steps per epoch of the row's training set, measured?).

  Measured from the training log (the model folder's metrics.jsonl, whose
  records carry step and fractional epoch; a relative model_dir is under
  `workdir`, `read_sweeps` rows carry absolute ones) where it is there; else
  estimated as hours x frames per hour / frame stride / batch size (the
  samples `sweeps.cost` counts), which a published folder without its
  models falls back to. NaN if neither is known.
  """
  model_dir = row.get("model_dir")
  if model_dir:
    train_dir = os.path.join(workdir, model_dir)
    for record in reversed(
        _metrics_records(os.path.join(train_dir, "metrics.jsonl"))
    ):
      if record.get("phase") == "train" and record.get("epoch", 0) > 0:
        return record["step"] / record["epoch"], True
  hours = run_groups.metric_value(row, "train_hours")
  if not math.isfinite(hours):
    hours = hours_of(row)
  stride = run_groups.config_value(row, "data.frame_stride")
  batch = run_groups.config_value(row, "train.batch_size")
  if not (stride and batch and math.isfinite(hours)):
    return math.nan, False
  samples = hours * cost.FRAMES_PER_HOUR / stride
  return float(math.floor(samples / batch)), False


def _mean(rows: Sequence[dict], metric: str) -> float:
  values = [run_groups.metric_value(r, metric) for r in rows]
  values = [v for v in values if math.isfinite(v)]
  return float(np.mean(values)) if values else math.nan


class CellSummary(NamedTuple):
  """The numbers of one cell (counts and times are means over seeds).

  Attributes:
    ade: val ADE [m] with its 95 % interval (`intervals.metric_interval`).
    counts: {"completed", "off_reference", "collisions",
      "passive_rear_collisions", "num_scenes": mean over seeds (NaN absent)}.
    not_failed_5s, not_failed: share of scenes (all seeds) with no collision
      or off-reference stop within 5 s / over the whole scene (NaN without
      per-scene data).
    train_steps, train_hours, train_seconds: means over seeds.
    epochs: train steps / steps per epoch; epochs_measured: from the log.
    seeds: rows of the cell.
    survival: pooled `survival.SurvivalCurve`, None without per-scene data.
  """

  ade: intervals.Interval
  counts: dict[str, float]
  not_failed_5s: float
  not_failed: float
  train_steps: float
  train_hours: float
  train_seconds: float
  epochs: float
  epochs_measured: bool
  seeds: int
  survival: survival.SurvivalCurve | None

  @property
  def reached(self) -> float:
    """Scenes that reached their end, counting a stop caused only by a
    log-replayed agent running into a slower ego from behind (passive rear)
    as reached; completed alone where rows lack the passive count."""
    passive = self.counts["passive_rear_collisions"]
    return self.counts["completed"] + (passive if math.isfinite(passive) else 0)


def summarise_cell(cell: Cell, workdir: str = "") -> CellSummary:
  """The cell's `CellSummary`; a relative model_dir is under `workdir`."""
  rows = cell.rows
  stops = [survival.row_stops(r) for r in rows]
  pooled = [s for row_stops in stops if row_stops for s in row_stops]
  per_epoch = [steps_per_epoch(r, workdir) for r in rows]
  train_steps = _mean(rows, "train_steps")
  epochs = [
      run_groups.metric_value(r, "train_steps") / n
      for r, (n, _) in zip(rows, per_epoch)
      if n and math.isfinite(n)
  ]
  return CellSummary(
      ade=intervals.metric_interval(rows, "ade"),
      counts={
          key: _mean(rows, key)
          for key in (
              "completed",
              "off_reference",
              "collisions",
              "passive_rear_collisions",
              "num_scenes",
          )
      },
      not_failed_5s=survival.not_failed_share(pooled),
      not_failed=survival.not_failed_share(pooled, horizon_s=None),
      train_steps=train_steps,
      train_hours=_mean(rows, "train_hours"),
      train_seconds=_mean(rows, "train_seconds"),
      epochs=float(np.nanmean(epochs)) if epochs else math.nan,
      epochs_measured=bool(per_epoch) and all(m for _, m in per_epoch),
      seeds=len(rows),
      survival=_survival_of(rows, pooled),
  )


def _survival_of(rows, pooled) -> survival.SurvivalCurve | None:
  """The pooled curve over the whole scene (its last step included)."""
  if not pooled:
    return None
  length = survival.scene_length(rows)
  latest = max(s.step for s in pooled)
  return survival.survival_curve(pooled, num_steps=max(length or 0, latest) + 1)


def ade_text(interval: intervals.Interval) -> str:
  """ "e [low, high]" with training noise (>= 2 seeds), else "e (1 seed)"."""
  if not math.isfinite(interval.estimate):
    return "n/a"
  if interval.seed_noise and interval.bounded:
    return f"{interval.estimate:.3f} [{interval.low:.3f}, {interval.high:.3f}]"
  return f"{interval.estimate:.3f} ({interval.seeds} seed)"


def _count_text(value: float, scenes: float) -> str:
  if not math.isfinite(value):
    return "n/a"
  of = f" / {scenes:g}" if math.isfinite(scenes) else ""
  return f"{value:g}{of}"


def _share_text(share: float) -> str:
  return "n/a" if not math.isfinite(share) else f"{100 * share:.0f} %"


TABLE_HEADER = (
    "| hours | SGD steps | epochs | val ADE [m] | completed | reached "
    "| not failed by 5 s | not failed, whole scene | off reference "
    "| collisions | train s | seeds |"
)


def table_markdown(summaries: Sequence[tuple[Cell, CellSummary]]) -> str:
  """One setting's table: a line per (hours, step budget).

  "SGD steps" is the budget, with the steps trained beside it where they
  differ; "epochs" is prefixed "≈" where estimated from the config; counts
  are seed means "of N scenes"; "reached" counts passive-rear stops as
  reached (the issue's completion goal).
  """
  lines = [TABLE_HEADER, "|" + "---|" * TABLE_HEADER.count(" | ") + "---|"]
  for cell, s in summaries:
    steps = f"{cell.steps}"
    if math.isfinite(s.train_steps) and round(s.train_steps) != cell.steps:
      steps += f" (ran {s.train_steps:g})"
    epochs = "n/a"
    if math.isfinite(s.epochs):
      epochs = f"{'' if s.epochs_measured else '≈'}{s.epochs:.3g}"
    scenes = s.counts["num_scenes"]
    lines.append(
        "| "
        + " | ".join(
            [
                f"{cell.hours:g}",
                steps,
                epochs,
                ade_text(s.ade),
                _count_text(s.counts["completed"], scenes),
                _count_text(s.reached, scenes),
                _share_text(s.not_failed_5s),
                _share_text(s.not_failed),
                _count_text(s.counts["off_reference"], scenes),
                _count_text(s.counts["collisions"], scenes),
                fmt(s.train_seconds),
                str(s.seeds),
            ]
        )
        + " |"
    )
  return "\n".join(lines)


def evaluation_seconds(row: dict) -> float:
  """Estimated seconds of one run's evaluation (`sweeps.cost`'s measured
  rate over the forwards it counts for the row's config)."""
  config = ml_collections.ConfigDict(row["config"])
  work = cost.count_work([plan.Run(row["cell"], int(row["seed"]), config)])
  return cost.estimate(cost.Work(forwards=work.forwards), config).seconds


def measured_evaluation_seconds(row: dict, workdir: str = "") -> float:
  """Seconds from the row's last checkpoint to its evaluation's done.json
  (file times under [WORKDIR/]model_dir: the evaluation's whole wall time,
  validation data and pictures included); NaN where the model folder is not
  there or holds other than one finished evaluation."""
  model_dir = row.get("model_dir")
  if not model_dir:
    return math.nan
  folder = os.path.join(workdir, model_dir)
  done = glob.glob(os.path.join(folder, "eval_*", "done.json"))
  checkpoints = glob.glob(os.path.join(folder, "checkpoints", "*"))
  if len(done) != 1 or not checkpoints:
    return math.nan
  last = max(os.path.getmtime(c) for c in checkpoints)
  seconds = os.path.getmtime(done[0]) - last
  return seconds if seconds > 0 else math.nan


def run_evaluation_seconds(rows: Sequence[dict]) -> tuple[float, str]:
  """(seconds of one evaluation, basis): the median measured over `rows`
  (`measured_evaluation_seconds`; model_dir absolute, as `read_sweeps`
  gives) where any is, else `evaluation_seconds` of the first row; (NaN,
  "") without rows."""
  if not rows:
    return math.nan, ""
  measured = [
      t for r in rows if math.isfinite(t := measured_evaluation_seconds(r))
  ]
  if measured:
    return float(np.median(measured)), (
        f"median measured over {len(measured)} "
        f"run{'s' if len(measured) != 1 else ''} (file times)"
    )
  return evaluation_seconds(rows[0]), "`sweeps/cost.py`'s measured rate"


class Verdict(NamedTuple):
  """The rule's output on the rows.

  Attributes:
    budgets: {hours: chosen step budget, None = needs a longer budget}.
    seconds_per_step: the pilot's median training seconds per step.
    eval_seconds: evaluation seconds of one run; eval_basis: how found.
    run_seconds: {hours: estimated seconds of one run at its budget}.
    spent_seconds: what the rows already took (training measured, each
      evaluation measured where its files are, else `eval_seconds`).
    budget_seconds: the whole budget; planned_runs: runs at the chosen size.
    largest_size: the largest affordable hours (None: none fits or no size
      has a budget).
  """

  budgets: dict[float, int | None]
  seconds_per_step: float
  eval_seconds: float
  eval_basis: str
  run_seconds: dict[float, float]
  spent_seconds: float
  budget_seconds: float
  planned_runs: int
  largest_size: float | None


def rule_points(cells: Sequence[Cell]) -> list[learning_curve.Point]:
  """The rule's pilot points: one per row of the `RULE_SETTING` cells."""
  return [
      learning_curve.Point(
          hours=cell.hours,
          steps=cell.steps,
          seed=int(row["seed"]),
          val_ade=run_groups.metric_value(row, "ade"),
          seconds=run_groups.metric_value(row, "train_seconds"),
      )
      for cell in cells
      if cell.setting == RULE_SETTING
      for row in cell.rows
  ]


def verdict(
    cells: Sequence[Cell],
    budget_hours: float = BUDGET_HOURS,
    planned_runs: int = PLANNED_RUNS,
) -> Verdict:
  """`learning_curve.step_budgets` over the rule setting's rows, and
  `largest_affordable_size` of the planned runs in what the budget has left
  after the rows' own time.

  A run of size h is estimated as its chosen budget x the median seconds per
  step plus one evaluation (`run_evaluation_seconds`, measured where the
  rows' model folders are); a size whose curve needs a longer budget has no
  estimate and cannot be chosen.
  """
  points = rule_points(cells)
  budgets = learning_curve.step_budgets(points)
  rate = learning_curve.seconds_per_step(
      [p for p in points if math.isfinite(p.seconds)]
  )
  rule_rows = [r for c in cells if c.setting == RULE_SETTING for r in c.rows]
  all_rows = [r for c in cells for r in c.rows]
  eval_seconds, eval_basis = run_evaluation_seconds(rule_rows)

  def spent_evaluating(row):
    measured = measured_evaluation_seconds(row)
    return measured if math.isfinite(measured) else eval_seconds

  run_seconds = {
      h: (b * rate + eval_seconds) if b is not None else math.nan
      for h, b in budgets.items()
  }
  spent = sum(
      np.nan_to_num(run_groups.metric_value(r, "train_seconds"))
      + spent_evaluating(r)
      for r in all_rows
  )
  budget_seconds = budget_hours * 3600.0
  largest = learning_curve.largest_affordable_size(
      run_seconds, planned_runs, budget_seconds - spent
  )
  return Verdict(
      budgets=budgets,
      seconds_per_step=rate,
      eval_seconds=eval_seconds,
      eval_basis=eval_basis,
      run_seconds=run_seconds,
      spent_seconds=float(spent),
      budget_seconds=budget_seconds,
      planned_runs=planned_runs,
      largest_size=largest,
  )


def verdict_lines(
    result: Verdict, summaries: dict[tuple[str, float, int], CellSummary]
) -> list[str]:
  """Markdown bullets of the verdict; `summaries` by (setting, hours, steps)."""
  lines = []
  if not result.budgets:
    return [f"No {RULE_SETTING} rows: the rule has nothing to choose from."]
  for hours, budget in sorted(result.budgets.items()):
    choice = (
        f"{budget} steps"
        if budget is not None
        else "needs a longer budget (no budget within "
        f"{100 * learning_curve.WITHIN_FRACTION:g} % of the best with one "
        f"{learning_curve.LARGER_TRIED_FACTOR:g}x larger tried)"
    )
    estimate = result.run_seconds[hours]
    cost_text = (
        f"; one run ≈ {cost.describe_seconds(estimate)}"
        if math.isfinite(estimate)
        else ""
    )
    lines.append(f"{hours:g} h: {choice}{cost_text}.")
  left = result.budget_seconds - result.spent_seconds
  lines.append(
      f"Time budget: {result.budget_seconds / 3600:g} h, of which these rows "
      f"took ≈ {cost.describe_seconds(result.spent_seconds)} "
      f"({cost.describe_seconds(max(left, 0.0))} left) for "
      f"{result.planned_runs} planned runs at one size (assumed: as many "
      "models as the first edition trained). A run is its budget x "
      f"{result.seconds_per_step:.3g} s per step (median of the rows) + "
      f"{cost.describe_seconds(result.eval_seconds)} evaluation "
      f"({result.eval_basis})."
  )
  if result.largest_size is None:
    why = (
        "no size with a chosen budget fits"
        if any(b is not None for b in result.budgets.values())
        else "no size has a chosen budget yet"
    )
    lines.append(f"Largest affordable size: none ({why}).")
    return lines
  budget = result.budgets[result.largest_size]
  lines.append(
      f"Largest affordable size: **{result.largest_size:g} h at {budget} "
      "steps**."
  )
  chosen = summaries.get((RULE_SETTING, result.largest_size, budget))
  if chosen is not None and math.isfinite(chosen.counts["num_scenes"]):
    share = chosen.reached / chosen.counts["num_scenes"]
    met = "met" if share >= COMPLETION_GOAL else "not met"
    lines.append(
        f"Completion goal (at least {100 * COMPLETION_GOAL:g} % of scenes "
        f"reach their end, passive-rear stops counted as reached) at that "
        f"scale: {100 * share:.0f} %, {met}."
    )
  return lines


def _lines(cells, summaries, x_of, group_of, value_of, label_of):
  """{setting: [Line per group]} of one metric."""
  by_setting: dict[str, dict[object, list]] = {}
  for cell in cells:
    by_setting.setdefault(cell.setting, {}).setdefault(
        group_of(cell), []
    ).append(cell)
  out = {}
  for setting, groups in by_setting.items():
    out[setting] = []
    for group, members in sorted(groups.items()):
      members = sorted(members, key=x_of)
      values = [value_of(summaries[_key(c)]) for c in members]
      out[setting].append(
          Line(
              label=label_of(group),
              x=[x_of(c) for c in members],
              y=[v[0] for v in values],
              low=[v[1] for v in values],
              high=[v[2] for v in values],
          )
      )
  return out


def _key(cell: Cell) -> tuple[str, float, int]:
  return (cell.setting, cell.hours, cell.steps)


def _ade_value(s: CellSummary):
  if s.ade.seed_noise and s.ade.bounded:
    return s.ade.estimate, s.ade.low, s.ade.high
  return s.ade.estimate, math.nan, math.nan


def write_figures(
    cells: Sequence[Cell],
    summaries: dict[tuple[str, float, int], CellSummary],
    figures_dir: str,
) -> list[str]:
  """Draws the report's figures into `figures_dir`; returns their paths."""
  axes = {
      "steps": (
          "SGD steps",
          lambda c: c.steps,
          lambda c: c.hours,
          lambda h: f"{h:g} h",
      ),
      "hours": (
          "training hours",
          lambda c: c.hours,
          lambda c: c.steps,
          lambda s: f"{s} steps",
      ),
  }
  paths = []
  for name, (xlabel, x_of, group_of, label_of) in axes.items():
    ade = _lines(cells, summaries, x_of, group_of, _ade_value, label_of)
    paths.append(
        learning_curve_plots.plot_line_grid(
            {"val ADE [m]": ade},
            os.path.join(figures_dir, f"ade_vs_{name}.png"),
            xlabel,
        )
    )
    counts = {
        label: _lines(
            cells,
            summaries,
            x_of,
            group_of,
            lambda s, k=key: (s.counts[k], math.nan, math.nan),
            label_of,
        )
        for key, label in COUNT_METRICS
    }
    scenes = max(
        (s.counts["num_scenes"] for s in summaries.values()),
        key=lambda n: n if math.isfinite(n) else -1.0,
    )
    limits = (
        {label: (-0.5, scenes + 0.5) for _, label in COUNT_METRICS}
        if math.isfinite(scenes)
        else None
    )
    paths.append(
        learning_curve_plots.plot_line_grid(
            counts,
            os.path.join(figures_dir, f"closed_loop_vs_{name}.png"),
            xlabel,
            y_limits=limits,
        )
    )
  for setting in dict.fromkeys(c.setting for c in cells):
    panels: dict[str, dict[str, object]] = {}
    own = [c for c in cells if c.setting == setting]
    for cell in own:
      panels.setdefault(f"{cell.hours:g} h", {})[f"{cell.steps} steps"] = (
          summaries[_key(cell)].survival
      )
    paths.append(
        learning_curve_plots.plot_survival_grid(
            panels,
            os.path.join(figures_dir, f"survival_{setting}.png"),
            title=f"{setting}: closed-loop scenes still driving "
            "(log replay, all seeds pooled)",
            mark_s=survival.SHORT_HORIZON_S,
            columns=[f"{n} steps" for n in sorted({c.steps for c in own})],
        )
    )
  return paths


def render_report(
    cells: Sequence[Cell],
    summaries: dict[tuple[str, float, int], CellSummary],
    result: Verdict,
    figure_paths: Sequence[str],
    out_dir: str,
    finetuned: Sequence[finetune_check.FinetuneCheck] = (),
) -> str:
  """The markdown text of learning_curve.md (figure paths relative to it);
  `finetuned` adds the fine-tuning check's table."""
  out = [
      "# Learning curves",
      "",
      "Val ADE: seed mean [95 % interval over scenes and seeds] where a cell "
      'has >= 2 seeds, else "(1 seed)". Closed loop (log replay): seed-mean '
      'scene counts; "reached" counts a stop caused only by a log-replayed '
      'agent running into a slower ego from behind as reached; "not failed" '
      "is the share of scenes (seeds pooled) with no collision or "
      "off-reference stop within 5 s / over the whole scene. Epochs marked ≈ "
      "are estimated from the config (no training log beside the rows).",
      "",
  ]
  for setting in dict.fromkeys(c.setting for c in cells):
    own = [(c, summaries[_key(c)]) for c in cells if c.setting == setting]
    out += [f"## {setting}", "", table_markdown(own), ""]
  out += [
      "## The rule's verdict",
      "",
      f"Rule (`avplan_jax/sweeps/learning_curve.py`, fixed before the curves "
      f"ran): per size, the smallest step budget whose {RULE_SETTING} val ADE "
      f"(seed mean) is within {100 * learning_curve.WITHIN_FRACTION:g} % of "
      f"the best budget tried, with one at least "
      f"{learning_curve.LARGER_TRIED_FACTOR:g}x larger tried; then the "
      "largest size whose planned runs fit the time budget.",
      "",
  ]
  out += [f"- {line}" for line in verdict_lines(result, summaries)]
  out.append("")
  if finetuned:
    out += [
        "## Fine-tuning check",
        "",
        "Fine-tuned twins (the paper's ratio: a tenth of the training set, "
        "2 epochs, lr / 10) against their base models: does fine-tuning "
        "still move loss and val ADE at this scale?",
        "",
        finetune_check.markdown(finetuned),
        "",
    ]
  if figure_paths:
    out += ["## Figures", ""]
    for path in figure_paths:
      name = os.path.basename(path)
      out += [f"![{name}]({os.path.relpath(path, out_dir)})", ""]
  return "\n".join(out)


def _payload(cells, summaries, result: Verdict, finetuned=()) -> dict:
  def cell_entry(cell):
    s = summaries[_key(cell)]
    return {
        "setting": cell.setting,
        "hours": cell.hours,
        "steps": cell.steps,
        "seeds": s.seeds,
        "ade": s.ade.estimate,
        "ade_low": s.ade.low if s.ade.seed_noise else math.nan,
        "ade_high": s.ade.high if s.ade.seed_noise else math.nan,
        **{k: v for k, v in s.counts.items()},
        "reached": s.reached,
        "not_failed_5s": s.not_failed_5s,
        "not_failed": s.not_failed,
        "train_steps": s.train_steps,
        "train_hours": s.train_hours,
        "epochs": s.epochs,
        "epochs_measured": s.epochs_measured,
        "train_seconds": s.train_seconds,
    }

  return {
      "cells": [cell_entry(c) for c in cells],
      "verdict": {
          "budgets": {f"{h:g}": b for h, b in result.budgets.items()},
          "seconds_per_step": result.seconds_per_step,
          "eval_seconds": result.eval_seconds,
          "eval_basis": result.eval_basis,
          "run_seconds": {f"{h:g}": s for h, s in result.run_seconds.items()},
          "spent_seconds": result.spent_seconds,
          "budget_seconds": result.budget_seconds,
          "planned_runs": result.planned_runs,
          "largest_size": result.largest_size,
      },
      "finetune_checks": [c._asdict() for c in finetuned],
  }


def read_sweeps(workdirs: Sequence[str]) -> list[dict]:
  """The rows of several sweep workdirs (e.g. one per step budget), each
  row's model_dir made absolute under the workdir it came from; a run found
  in two workdirs with the same config hash is kept once.

  Raises:
    ValueError: one run in two workdirs made by different configs.
    FileNotFoundError: a workdir that is not there (a mistyped name would
      otherwise leave its cells out without a word).
  """
  rows, seen = [], {}
  for workdir in workdirs:
    if not os.path.isdir(workdir):
      raise FileNotFoundError(f"{workdir}: no such sweep workdir")
    for row in results.read_rows(workdir):
      if row.get("model_dir"):
        row = dict(row, model_dir=os.path.join(workdir, row["model_dir"]))
      name, made_by = row.get("run"), row.get("config_hash")
      if name in seen:
        if seen[name][0] != made_by:
          raise ValueError(
              f"run {name!r} is in {seen[name][1]} and {workdir} with "
              f"different configs ({seen[name][0]} and {made_by})"
          )
        continue
      seen[name] = (made_by, workdir)
      rows.append(row)
  return rows


def write_report(
    workdirs: str | Sequence[str],
    out_dir: str | None = None,
    budget_hours: float = BUDGET_HOURS,
    planned_runs: int = PLANNED_RUNS,
) -> str:
  """Writes OUT/learning_curve.md, .json and figures/; returns the markdown.

  `workdirs`: one sweep workdir or several (`read_sweeps`). `out_dir`
  defaults to the first; another folder leaves the sweep folders as they
  were (their rows and training logs are only read).

  Raises:
    FileNotFoundError: no result rows under any WORKDIR/results.
  """
  workdirs = [workdirs] if isinstance(workdirs, str) else list(workdirs)
  out_dir = out_dir or workdirs[0]
  rows = read_sweeps(workdirs)
  cells = cells_of(rows)
  if not cells:
    raise FileNotFoundError(
        f"{', '.join(os.path.join(w, 'results') for w in workdirs)}: no "
        "result rows (results/<cell>__seed<k>.json)"
    )
  summaries = {_key(c): summarise_cell(c) for c in cells}
  result = verdict(cells, budget_hours, planned_runs)
  figure_paths = write_figures(
      cells, summaries, os.path.join(out_dir, "figures")
  )
  finetuned = finetune_check.checks(rows)
  text = render_report(
      cells, summaries, result, figure_paths, out_dir, finetuned=finetuned
  )
  os.makedirs(out_dir, exist_ok=True)
  with open(os.path.join(out_dir, "learning_curve.md"), "w") as f:
    f.write(text)
  report.write_json(
      _payload(cells, summaries, result, finetuned),
      os.path.join(out_dir, "learning_curve.json"),
  )
  return text
