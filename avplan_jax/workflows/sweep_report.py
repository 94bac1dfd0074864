"""The findings report of a sweep workdir: WORKDIR/report.md.

  python -c "from avplan_jax.workflows import sweep_report; sweep_report.write_report('/tmp/grid')"

The report states the scale the rows were run at (from their configs and
metrics), how precise the evaluation is (the AV-grade model's ADE interval
half-width and the collisions it saw), the fixed verdict criteria
(`findings.CRITERIA`), each finding of the study the rows can test with its
checks (95 % intervals, `intervals`) and verdict, the findings the rows cannot
test and why, the range x FoV grid, the summary of every cell (none is left
out) and the figures (`sweep_figures`). A single-seed number says "1 seed".

The verdicts follow the criteria edition the rows name (`findings.rows_edition`;
rows made before editions existed are edition 1's, and their report is as it
was). Under edition 2 the report also says which criteria are new in it, how
many of the AV-grade cell's scenes end off the reference (`measurability`), and
each inconclusive check's minimum detectable effect.
"""

from __future__ import annotations

import math
import os
from typing import Callable, Sequence

from avplan_jax.evaluation import report
from avplan_jax.plots import sweep_figures
from avplan_jax.sweeps import findings
from avplan_jax.sweeps import intervals
from avplan_jax.sweeps import measurability
from avplan_jax.sweeps import results
from avplan_jax.sweeps import run_groups
from avplan_jax.sweeps.findings import fmt, fmt_interval

TABLE_METRICS = (
    ("ade", "ADE [m]"),
    ("fde", "FDE [m]"),
    ("collision_rate", "collision rate (per scene step)"),
    ("off_reference_rate", "off-reference rate (per scene step)"),
)

FIGURE_CAPTIONS = {
    "grid_collision_rate.png": "Collision rate over training range × FoV",
    "grid_ade.png": "ADE over training range × FoV",
    "grid_ade_finetuned.png": "ADE over training range × FoV after fine-tuning",
    "quantity_bars.png": "1x AV-grade vs 10x degraded vs 10x degraded + fine-tuning",
    "quantity_lines.png": "Metrics vs training hours",
    "geometric_noise.png": "ADE vs positional (IoU) and rotational noise",
    "influence.png": "Proportion of influential agents by distance and bearing",
    "step_error.png": "Open-loop error per future step",
}


def distinct(values: Sequence) -> str:
  """Distinct values, sorted, formatted; "a–b" if more than 4 numbers; "?" if none."""
  present = [v for v in values if v is not None]
  numbers = sorted(
      {
          float(v)
          for v in present
          if isinstance(v, (int, float))
          and not isinstance(v, bool)
          and math.isfinite(v)
      }
  )
  others = sorted(
      {
          str(v)
          for v in present
          if not isinstance(v, (int, float)) or isinstance(v, bool)
      }
  )
  if len(numbers) > 4:
    text = [f"{fmt(numbers[0])}–{fmt(numbers[-1])}"]
  else:
    text = [fmt(v) for v in numbers]
  return ", ".join(text + others) or "?"


def _over_rows(rows, getter: Callable[[dict], object]) -> str:
  return distinct([getter(r) for r in rows])


def scale_lines(rows: Sequence[dict]) -> list[str]:
  """Markdown bullets of the scale of the runs (config fields and measured sizes)."""

  def config(dotted):
    return _over_rows(rows, lambda r: run_groups.config_value(r, dotted))

  def metric(name, factor=1.0):
    return _over_rows(rows, lambda r: run_groups.metric_value(r, name) * factor)

  def raster_size(row):
    size = run_groups.config_value(row, "raster.size")
    return (
        f"{size[0]}×{size[1]} px" if isinstance(size, (list, tuple)) else None
    )

  cells = sorted({r["cell"] for r in rows})
  seeds = [sum(r["cell"] == c for r in rows) for c in cells]
  finetuned = [
      r for r in rows if run_groups.config_value(r, "finetune.enabled")
  ]
  lines = [
      f"Runs: {len(rows)} in {len(cells)} cells; sweeps: "
      f"{', '.join(sorted({str(r.get('sweep')) for r in rows}))}.",
      models_line(rows),
      f"Training data: {config('data.train_hours')} h per cell (config "
      f"data.train_hours; measured {metric('train_hours')} h), "
      f"source {config('data.source')}, frame stride {config('data.frame_stride')}.",
      # Trained epochs, not train.epochs: a step cap (train.max_steps) ends
      # the second edition's runs after ~13 of the config's 1000.
      f"Training: {_over_rows(rows, trained_epochs)} epochs, batch "
      f"{config('train.batch_size')}, "
      f"{metric('train_steps')} steps and {metric('train_seconds')} s per run.",
      f"Model: {config('model.name')} (width {config('model.width')}, "
      f"{config('model.dtype')}); raster {_over_rows(rows, raster_size)} at "
      f"{config('raster.pixel_size')} m/px.",
  ]
  if finetuned:

    def finetune_config(field):
      return _over_rows(
          finetuned, lambda r: run_groups.config_value(r, f"finetune.{field}")
      )

    measured = _over_rows(
        finetuned, lambda r: run_groups.metric_value(r, "finetune_hours")
    )
    lines.append(
        f"Fine-tuning ({len(finetuned)} runs): {finetune_config('epochs')} epochs on "
        f"AV-grade data, fraction {finetune_config('train_fraction')} of the training "
        f"hours ({measured} h measured), learning rate × "
        f"{finetune_config('learning_rate_factor')}."
    )
  lines += [
      f"Validation (AV-grade input): {config('data.val_hours')} h; open loop "
      f"{metric('num_samples')} samples; closed loop {metric('num_scenes')} scenes, "
      f"{metric('scene_steps')} scene steps ({metric('simulated_steps')} "
      f"simulated), {metric('distance_m', 1e-3)} km per run.",
      f"Seeds per cell: {distinct(seeds)}. Intervals are 95 %: a paired bootstrap "
      "over validation scenes combined with a Student-t interval over seeds; "
      "event rates per cell: exact Poisson on the counts summed over seeds "
      "(`avplan_jax/sweeps/intervals.py`).",
  ]
  if max(seeds) < 2:
    lines.append(
        "Every cell has a single seed: training noise is unmeasured, so "
        f'no check can be more than "{findings.INCONCLUSIVE}"; run '
        "more seeds (`--config.sweep.seeds`)."
    )
  return lines


def models_line(rows: Sequence[dict]) -> str:
  """How many distinct models the rows trained (`run_groups.distinct_models`):
  a row copied from another sweep, or re-evaluating another row's model, is
  no new model."""
  models, copied, again = run_groups.distinct_models(rows)
  notes = []
  if copied:
    notes.append(
        f"{copied} rows copied from another sweep (`copied_from`), whose "
        "models were trained there"
    )
  if again:
    notes.append(f"{again} rows evaluate a model another row here evaluates")
  line = f"Distinct models among these rows: {models} of {len(rows)}"
  return line + (f"; {'; '.join(notes)}." if notes else ".")


def _metric_or_none(row: dict, name: str):
  value = (row.get("metrics") or {}).get(name)
  return value if isinstance(value, (int, float)) else None


def trained_epochs(row: dict, phase: str = "train") -> float | None:
  """Epochs a row's run trained in `phase` ("train" or "finetune"): the
  measured `train_epochs` / `finetune_epochs`, else the config's epochs
  (exact without a step cap); None for a capped run that did not count them.
  """
  measured = _metric_or_none(
      row, "train_epochs" if phase == "train" else "finetune_epochs"
  )
  if measured is not None:
    return measured
  if (
      phase == "train"
      and (run_groups.config_value(row, "train.max_steps") or -1) > 0
  ):
    return None  # a capped run: the config's epochs were not all trained
  return run_groups.config_value(row, f"{phase}.epochs")


def cell_budget(cell_rows: Sequence[dict], rows: Sequence[dict]) -> tuple:
  """(SGD steps, training data hours, epochs) of one cell over its seeds, as
  text; a fine-tuned cell's read "base + fine-tuning FT".

  Steps: the rows' own (`base_train_steps`, `train_steps`); rows made before
  `base_train_steps` existed give a fine-tuned cell's base steps through the
  row of its base model among `rows`. Epochs: the rows' measured
  `train_epochs` / `finetune_epochs`, else the config's epochs (exact for
  rows without a step cap); "?" where neither is known.
  """
  steps_of = {}
  for row in rows:
    key = run_groups.model_key(row)
    if key and "/" not in key and _metric_or_none(row, "train_steps"):
      steps_of[key] = row["metrics"]["train_steps"]

  def base_steps(row):
    if _metric_or_none(row, "base_train_steps") is not None:
      return row["metrics"]["base_train_steps"]
    if not run_groups.config_value(row, "finetune.enabled"):
      return _metric_or_none(row, "train_steps")
    key = run_groups.model_key(row) or ""
    return steps_of.get(key.split("/")[0])

  def over(getter):
    return _over_rows(cell_rows, getter)

  steps = over(base_steps)
  hours = over(lambda r: _metric_or_none(r, "train_hours"))
  trained = over(lambda r: trained_epochs(r, "train"))
  if not all(run_groups.config_value(r, "finetune.enabled") for r in cell_rows):
    return steps, hours, trained
  return (
      f"{steps} + {over(lambda r: _metric_or_none(r, 'train_steps'))} FT",
      f"{hours} + {over(lambda r: _metric_or_none(r, 'finetune_hours'))} FT",
      f"{trained} + {over(lambda r: trained_epochs(r, 'finetune'))} FT",
  )


def precision_lines(groups: dict) -> list[str]:
  """How precise the evaluation is: the AV-grade model's (fewest hours) ADE
  interval half-width and the collisions it saw, or why they are unknown."""
  av = [
      g
      for s, g in groups.items()
      if s.perception.is_av_grade and not s.finetune
  ]
  if not av:
    return ["No AV-grade cell: the evaluation's precision is not reported."]
  group = min(av, key=lambda g: g.setting.train_hours)
  ade = intervals.metric_interval(group.rows, "ade")
  collisions = intervals.metric_interval(group.rows, "collision_rate")
  lines = [
      f"AV-grade model ({group.setting.train_hours:g} h): ADE "
      f"{fmt_interval(ade)}, half-width {fmt(ade.half_width)} m (compare "
      "with the effects below)."
  ]
  if collisions.events >= 0:
    steps = sum(
        (intervals.rate_counts(r, "collision_rate") or (0, 0))[1]
        for r in group.rows
    )
    lines.append(
        f"AV-grade model: {collisions.events} collisions in {int(steps)} "
        f"steps over {len(group.rows)} seed(s); collision rate "
        f"{fmt_interval(collisions)}."
    )
  else:
    lines.append("AV-grade model: no closed-loop counts in these rows.")
  return lines


def criteria_lines(edition: int = findings.FIRST_EDITION) -> list[str]:
  """The verdict criteria of `edition`, as fixed in `findings` (the same for
  every sweep); edition 2 lists its new criteria after edition 1's."""
  return findings.criteria_items(edition)


def measurability_lines(groups: dict) -> list[str]:
  """Edition 2: whether the sweep's closed-loop checks can measure anything,
  by the share of the AV-grade cell's scenes (fewest hours) that end off the
  reference (`measurability`)."""
  av = [
      g
      for s, g in groups.items()
      if s.perception.is_av_grade and not s.finetune
  ]
  if not av:
    return []
  group = min(av, key=lambda g: g.setting.train_hours)
  ended, scenes = measurability.off_reference_share(group.rows)
  if not scenes:
    return ["AV-grade model: no closed-loop stop counts in these rows."]
  limit = f"{100 * measurability.MAX_OFF_REFERENCE_SHARE:g} %"
  consequence = (
      f'more than {limit}: its closed-loop checks are "'
      f'{findings.NOT_MEASURABLE}"'
      if measurability.not_measurable_reason(group.rows)
      else f"at most {limit}: its closed-loop checks are judged"
  )
  return [
      f"AV-grade model ({group.setting.train_hours:g} h): {ended} of "
      f"{scenes} closed-loop scenes ({fmt(100.0 * ended / scenes)} %) end "
      f"off the reference over {len(group.rows)} seed(s), {consequence}."
  ]


def grid_markdown(groups: dict, metric: str, finetune: bool = False) -> str:
  """Range x FoV markdown table of the value [95 % interval] (seeds) per cell;
  "n/a" where missing."""
  hours = run_groups.grid_hours(groups, finetune)
  cells = run_groups.grid_groups(groups, metric, finetune, hours)
  header = (
      "| range \\ FoV | "
      + " | ".join(f"{f:g}°" for f in run_groups.FOVS_DEG)
      + " |"
  )
  lines = [header, "|" + "---|" * (len(run_groups.FOVS_DEG) + 1)]
  for range_m in run_groups.RANGES_M:
    entries = [
        fmt_interval(
            intervals.metric_interval(cells[(range_m, f)].rows, metric)
        )
        if (range_m, f) in cells
        else "n/a"
        for f in run_groups.FOVS_DEG
    ]
    lines.append(
        f"| {run_groups.range_label(range_m)} | " + " | ".join(entries) + " |"
    )
  return "\n".join(lines)


def closed_loop_reach(cell_rows: Sequence[dict]) -> tuple[str, str]:
  """(scenes ending off the reference "k of n (x %)", simulated steps) of a
  cell, summed over its seeds: where closed loop measures something
  (`measurability`); "n/a" without closed-loop counts."""
  ended, scenes = measurability.off_reference_share(cell_rows)
  simulated = [
      steps
      for steps in (_metric_or_none(r, "simulated_steps") for r in cell_rows)
      if steps is not None
  ]
  share = (
      f"{ended} of {scenes} ({fmt(100.0 * ended / scenes)} %)"
      if scenes
      else "n/a"
  )
  return share, (f"{int(sum(simulated))}" if simulated else "n/a")


def summary_table(
    rows: Sequence[dict], edition: int = findings.FIRST_EDITION
) -> str:
  """Markdown table of every cell: seeds, training budget (`cell_budget`:
  SGD steps, data hours, epochs), under edition 2 its closed-loop reach
  (`closed_loop_reach`), and value [95 % interval] of `TABLE_METRICS`."""
  settings, cell_rows = {}, {}
  for row in rows:
    settings.setdefault(row["cell"], run_groups.setting_of(row).label())
    cell_rows.setdefault(row["cell"], []).append(row)
  reach = edition != findings.FIRST_EDITION
  header = (
      "| cell | setting | seeds | SGD steps | data [h] | epochs | "
      + (
          "scenes ending off the reference | simulated steps | "
          if reach
          else ""
      )
      + " | ".join(label for _, label in TABLE_METRICS)
      + " |"
  )
  lines = [header, "|" + "---|" * (len(TABLE_METRICS) + 6 + 2 * reach)]
  for entry in sorted(results.summarise(list(rows)), key=lambda e: e["cell"]):
    values = []
    for metric, _ in TABLE_METRICS:
      mean = entry.get(f"{metric}_mean", math.nan)
      values.append(
          "n/a"
          if not math.isfinite(mean)
          else fmt_interval(
              intervals.metric_interval(cell_rows[entry["cell"]], metric)
          )
      )
    budget = list(cell_budget(cell_rows[entry["cell"]], rows))
    if reach:
      budget += closed_loop_reach(cell_rows[entry["cell"]])
    lines.append(
        f"| {entry['cell']} | {settings[entry['cell']]} | {entry['seeds']} | "
        + " | ".join(budget + values)
        + " |"
    )
  return "\n".join(lines)


def quantity_protocols_lines(groups: dict, rows: Sequence[dict]) -> list[str]:
  """Markdown of the quantity sweep's two protocols side by side, [] where
  the rows hold no equal-steps arm (`run_groups.quantity_comparison`).

  Per cell: its protocol (the paper's: 10x data in 10x the steps; equal
  steps: 10x data in the 1x cell's steps), SGD steps, hours, epochs
  (`cell_budget`) and val ADE minus the 1x AV-grade cell's, a paired
  contrast over scenes and seeds (`intervals.contrast_interval`).
  """
  comparison = run_groups.quantity_comparison(groups)
  if comparison is None or not (
      comparison.av_10x_equal_steps or comparison.degraded_equal_steps
  ):
    return []
  one_x = comparison.av_1x

  def line(protocol, group):
    steps, hours, epochs = cell_budget(group.rows, rows)
    delta = intervals.contrast_interval(
        [
            intervals.Term(1.0, group.rows),
            intervals.Term(-1.0, one_x.rows),
        ],
        "ade",
    )
    return (
        f"| {group.label} | {protocol} | {steps} | {hours} | {epochs} | "
        f"{findings.fmt_interval(delta)} |"
    )

  def arm(protocol, av, degraded):
    entries = [av] + [g for _, plain, tuned in degraded for g in (plain, tuned)]
    return [line(protocol, g) for g in entries if g is not None]

  steps, hours, epochs = cell_budget(one_x.rows, rows)
  out = [
      "## Quantity vs quality, both protocols",
      "",
      "The paper's protocol trains 10x the data for the same epochs (10x the "
      "SGD steps); the equal-steps arm trains it in the 1x cell's steps, so "
      "what differs from 1x is the data's diversity alone. ΔADE: the cell "
      "minus AV-grade 1x "
      f"({one_x.label}: {steps} steps, {hours} h, {epochs} epochs), "
      "value [95 % interval] (seeds).",
      "",
      "| cell | protocol | SGD steps | hours | epochs | ΔADE vs 1x [m] |",
      "|---|---|---|---|---|---|",
  ]
  out += arm("paper (10x steps)", comparison.av_10x, comparison.degraded)
  out += arm(
      "equal steps",
      comparison.av_10x_equal_steps,
      comparison.degraded_equal_steps,
  )
  return out + [""]


def render_report(
    rows: Sequence[dict],
    figure_paths: Sequence[str],
    workdir: str,
    out_dir: str | None = None,
) -> str:
  """The report's markdown text, for a report in `out_dir` (default `workdir`).

  Paths in it (the rows, the figures) are relative to that folder, so a
  committed report names no folder of the machine that made it.
  """
  here = out_dir or workdir
  rows_dir = os.path.relpath(os.path.join(workdir, "results"), here)
  rows_where = (
      "`results/` beside this report"
      if rows_dir == "results"
      else f"`{rows_dir}/` (relative to this report)"
  )
  groups = run_groups.group_by_setting(rows)
  edition = findings.rows_edition(rows)
  results_list = findings.all_findings(groups, edition)
  tested = [f for f in results_list if f.verdict is not None]
  untested = [f for f in results_list if f.verdict is None]
  out = [
      f"# Sweep report: {os.path.basename(os.path.normpath(workdir))}",
      "",
      'Findings of Chen et al., "What data do we need for training an AV '
      'motion planner?" (ICRA 2021), checked on the result rows in '
      f"{rows_where}.",
      "",
      "## Scale",
      "",
  ]
  out += [f"- {line}" for line in scale_lines(rows)]
  out += ["", "## Precision of the evaluation", ""]
  out += [f"- {line}" for line in precision_lines(groups)]
  if edition != findings.FIRST_EDITION:
    out += [f"- {line}" for line in measurability_lines(groups)]
  out += [
      "",
      "## Verdict criteria",
      "",
      findings.criteria_note(edition),
      "",
  ]
  out += [f"- {line}" for line in criteria_lines(edition)]
  out += ["", "## Findings", ""]
  if tested:
    out += ["| # | finding | verdict |", "|---|---|---|"]
    out += [
        f"| {results_list.index(f) + 1} | {f.title} | {f.verdict} |"
        for f in tested
    ]
    out.append("")
  for finding in tested:
    out += finding.section(results_list.index(finding) + 1, "###", claim=True)
  if untested:
    out += ["## Not testable with these rows", ""]
    for finding in untested:
      out.append(
          f"- {results_list.index(finding) + 1}. {finding.title}: "
          + "; ".join(finding.lines)
      )
    out.append("")
  out += quantity_protocols_lines(groups, rows)
  for finetune in (False, True):
    if run_groups.grid_hours(groups, finetune) is None:
      continue
    out += [
        f"## Range × FoV grid{' (fine-tuned)' if finetune else ''} at "
        f"{run_groups.grid_hours(groups, finetune):g} h",
        "",
    ]
    for metric, label in findings.METRICS:
      out += [
          f"{label}, value [95 % interval] (seeds):",
          "",
          grid_markdown(groups, metric, finetune),
          "",
      ]
  out += ["## All cells", "", summary_table(rows, edition), ""]
  if figure_paths:
    out += ["## Figures", ""]
    for path in figure_paths:
      name = os.path.basename(path)
      caption = FIGURE_CAPTIONS.get(name, name)
      out += [f"![{caption}]({os.path.relpath(path, here)})", ""]
  return "\n".join(out)


def write_report(workdir: str, out_dir: str | None = None) -> str:
  """Draws the figures and writes OUT_DIR/report.md; returns its absolute path.

  `out_dir` (default `workdir`) receives report.md and figures/; another
  folder leaves the sweep folder as it was (only its rows are read).

  Raises:
    ValueError: the workdir has no result rows.
  """
  rows = results.read_rows(workdir)
  if not rows:
    raise ValueError(
        f"write_report: no result rows in "
        f"{os.path.join(workdir, 'results')}"
    )
  figure_paths = sweep_figures.write_all_figures(workdir, out_dir)
  text = render_report(rows, figure_paths, workdir, out_dir)
  return report.write_text(text, os.path.join(out_dir or workdir, "report.md"))
