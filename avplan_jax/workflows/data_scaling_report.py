"""The data-scaling report of a sweep workdir: fits, figure, equivalent hours.

`write_report(workdir, out_dir)` reads the rows of a data-scaling sweep
(configs/sweeps/data_scaling.py; settings and hours from each row's config),
and per metric (`scaling_curves.METRICS`: val ADE, closed-loop share of
scenes not reaching their end, collision rate) and setting fits error =
a h^-b + c with bootstrap intervals over scenes and seeds, draws the log-log
figure (OUT/figures/data_scaling.png), and writes the equivalent-hours table:
the hours of each other setting whose fit matches the AV-grade fit at 1 h
and at the largest size measured, with the interval, "beyond the range
measured" where the fit has to extrapolate. With a cost model
(configs/sensor_budget.py) each sensor profile's equivalent hours are priced
as the sensor-budget report prices a fleet (`sensor_budget.collection_cost`):
what its data costs per AV-equivalent hour. Writes OUT/data_scaling.md and
OUT/data_scaling.json; returns the markdown.
"""

from __future__ import annotations

import math
import os
from typing import Sequence

import numpy as np

from avplan_jax.evaluation import report
from avplan_jax.plots import scaling_plots
from avplan_jax.sweeps import intervals
from avplan_jax.sweeps import results
from avplan_jax.sweeps import run_groups
from avplan_jax.sweeps import scaling
from avplan_jax.sweeps import scaling_curves
from avplan_jax.sweeps import sensor_budget
from avplan_jax.sweeps.run_groups import Perception

# The AV-grade sizes the equivalent hours are read at: 1 h (the issue's
# reference) and the largest size measured.
REFERENCE_HOURS = 1.0
FIGURE = "data_scaling.png"
FIT_POINTS = 50  # hours the fit and its band are drawn at, per setting


def _rows_of(rows, perception: Perception, hours: float) -> list[dict]:
  return [
      r
      for r in scaling_curves.base_rows(rows)
      if run_groups.setting_of(r).perception == perception
      and math.isclose(run_groups.setting_of(r).train_hours, hours)
  ]


def _mean(rows, metric) -> float:
  values = [run_groups.metric_value(r, metric) for r in rows]
  values = [v for v in values if math.isfinite(v)]
  return float(np.mean(values)) if values else math.nan


def _number(value: float, spec: str) -> str:
  return format(value, spec) if math.isfinite(value) else "n/a"


def cells_table(rows: Sequence[dict], curves) -> str:
  """Per setting and size: seeds, SGD steps, epochs and val ADE (seed means;
  epochs from the rows' `train_epochs` where recorded, else n/a)."""
  lines = [
      "| setting | hours | seeds | SGD steps | epochs | val ADE [m] |",
      "|---|---|---|---|---|---|",
  ]
  for perception, curve in curves.items():
    for hours in curve.hours:
      cell_rows = _rows_of(rows, perception, float(hours))
      if not cell_rows:
        continue
      ade = intervals.metric_interval(cell_rows, "ade")
      ade_text = _number(ade.estimate, ".3f")
      if ade.seed_noise and ade.bounded:
        ade_text += f" [{ade.low:.3f}, {ade.high:.3f}]"
      lines.append(
          f"| {curve.label} | {hours:g} | {len(cell_rows)} | "
          f"{_number(_mean(cell_rows, 'train_steps'), '.0f')} | "
          f"{_number(_mean(cell_rows, 'train_epochs'), '.3g')} | {ade_text} |"
      )
  return "\n".join(lines)


def _interval_text(bounds: tuple[float, float]) -> str:
  low, high = bounds
  if not (math.isfinite(low) and math.isfinite(high)):
    return "n/a"
  return f"[{low:.3g}, {high:.3g}]"


def fits_table(curves, fitted) -> str:
  """Per setting the fit's a, b, c with their bootstrap intervals."""
  lines = [
      "| setting | sizes measured | a | b | c (floor) | fitted draws |",
      "|---|---|---|---|---|---|",
  ]
  for perception, curve in curves.items():
    result = fitted[perception]
    bounds = scaling.parameter_intervals(result.draws)
    good = int(np.all(np.isfinite(result.draws), axis=1).sum())
    cells = [
        f"{getattr(result.fit, name):.3g} {_interval_text(bounds[name])}"
        if math.isfinite(getattr(result.fit, name))
        else "no fit"
        for name in "abc"
    ]
    lines.append(
        f"| {curve.label} | {int(curve.measured().sum())} | "
        + " | ".join(cells)
        + f" | {good} / {len(result.draws)} |"
    )
  return "\n".join(lines)


def _fleet_of(rows, perception: Perception):
  for row in scaling_curves.base_rows(rows):
    if run_groups.setting_of(row).perception == perception:
      return sensor_budget.row_fleet(row)
  return None


def cost_per_av_hour(
    fleet, equivalent: scaling_curves.Equivalent, budget_config
) -> tuple[float, float, float]:
  """(estimate, low, high) USD of the fleet's equivalent hours per AV-grade
  hour matched (`sensor_budget.usd_per_av_equivalent_hour`; the cost grows
  with the hours, so the interval maps through)."""
  return tuple(
      sensor_budget.usd_per_av_equivalent_hour(
          fleet, hours, equivalent.at_hours, budget_config
      )
      for hours in (equivalent.hours, equivalent.low, equivalent.high)
  )


def _usd(value: float) -> str:
  if math.isnan(value):
    return "n/a"
  if math.isinf(value):
    return "inf"
  return f"{value:,.0f}"


def equivalent_rows(rows, curves, fitted, at_hours, budget_config):
  """[(perception, {at: Equivalent}, {at: cost triple or None}, fleet or
  None)] of every setting but AV-grade (`fitted`: `scaling_curves.fit_curves`
  of `curves`; fleet: `sensor_budget.row_fleet`, None for a cut)."""
  av = next((p for p in curves if p.is_av_grade), None)
  if av is None:
    return []
  out = []
  for perception, curve in curves.items():
    if perception.is_av_grade:
      continue
    found, prices = {}, {}
    fleet = _fleet_of(rows, perception)
    for at in at_hours:
      found[at] = scaling_curves.equivalent_hours(
          curve, fitted[av], fitted[perception], at
      )
      prices[at] = (
          cost_per_av_hour(fleet, found[at], budget_config)
          if fleet and budget_config is not None
          else None
      )
    out.append((perception, found, prices, fleet))
  return out


def equivalent_table(
    entries, at_hours, av_fleet_costs: dict[float, float] | None
) -> str:
  """The equivalent-hours markdown table (one line per setting)."""
  head = ["setting"] + [
      f"hours matching AV-grade at {at:g} h" for at in at_hours
  ]
  if av_fleet_costs is not None:
    head += [f"USD per AV-equivalent hour at {at:g} h" for at in at_hours]
  lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
  for perception, found, prices, _ in entries:
    cells = [perception.label()] + [found[at].text() for at in at_hours]
    if av_fleet_costs is not None:
      for at in at_hours:
        price = prices[at]
        if price is None:
          cells.append("n/a (no sensor cost: a cut of the AV-grade logs)")
        else:
          estimate, low, high = price
          cells.append(f"{_usd(estimate)} [{_usd(low)}, {_usd(high)}]")
    lines.append("| " + " | ".join(cells) + " |")
  if av_fleet_costs is not None:
    costs = ", ".join(
        f"USD {_usd(v)} per hour at {at:g} h"
        for at, v in av_fleet_costs.items()
    )
    lines.append("")
    lines.append(
        f"Against AV-grade data itself: {costs}, under the same cost model "
        "(`sensor_budget.collection_cost`: sensors per vehicle needed plus "
        "driving per hour, configs/sensor_budget.py)."
    )
  return "\n".join(lines)


def _figure_lines(curves, fitted, level=intervals.LEVEL):
  lines = []
  for perception, curve in curves.items():
    result = fitted[perception]
    fit_hours, fit_errors, band_low, band_high = (), (), (), ()
    measured = curve.hours[curve.measured()]
    label = curve.label
    if all(map(math.isfinite, result.fit)) and measured.size:
      fit_hours = np.geomspace(measured.min(), measured.max(), FIT_POINTS)
      fit_errors = result.fit(fit_hours)
      band_low, band_high = scaling_curves.band(result.draws, fit_hours, level)
      a, b, c = result.fit
      label += f" ({a:.2g} h^-{b:.2g} + {c:.2g})"
    lines.append(
        scaling_plots.ScalingLine(
            label=label,
            hours=curve.hours,
            errors=result.errors,
            low=result.error_low,
            high=result.error_high,
            fit_hours=fit_hours,
            fit_errors=fit_errors,
            band_low=band_low,
            band_high=band_high,
        )
    )
  return lines


def write_report(
    workdir: str,
    out_dir: str | None = None,
    budget_config=None,
    draws: int = scaling.DRAWS,
    seed: int = intervals.BOOTSTRAP_SEED,
) -> str:
  """Writes OUT/data_scaling.md, .json and figures/; returns the markdown.

  `budget_config`: the sensor-budget cost model (configs/sensor_budget.py),
  None to leave the costs out. `draws`: bootstrap draws per interval; `seed`
  seeds them (a report is the same every time it is written).

  Raises:
    FileNotFoundError: no result rows under WORKDIR/results.
  """
  out_dir = out_dir or workdir
  rows = results.read_rows(workdir)
  if not scaling_curves.base_rows(rows):
    raise FileNotFoundError(
        f"{os.path.join(workdir, 'results')}: no result rows of models that "
        "were not fine-tuned (results/<cell>__seed<k>.json)"
    )
  rng = np.random.default_rng(seed)
  unmeasurable = scaling_curves.unmeasurable_sizes(rows)
  models, _, _ = run_groups.distinct_models(rows)
  out = [
      "# Data-scaling curves",
      "",
      f"{len(rows)} rows ({models} distinct models) from `{workdir}`. Per "
      "setting and metric, error = a h^-b + c fitted to the seed means per "
      "size (least squares, c >= 0); intervals: 95 % percentile bootstrap, "
      "scenes resampled once per draw for every setting (all were evaluated "
      "on the same validation scenes), seeds per size and setting. Closed "
      "loop is log replay.",
      "",
  ]
  payload = {"metrics": {}, "unmeasurable_sizes": unmeasurable}
  panels = {}
  all_curves = {}
  for metric in scaling_curves.METRICS:
    curves = scaling_curves.curves_of(rows, metric)
    if not curves or not any(c.measured().any() for c in curves.values()):
      continue
    all_curves[metric] = curves
  if "ade" in all_curves:
    out += ["## Cells", "", cells_table(rows, all_curves["ade"]), ""]
  if unmeasurable:
    out += [
        "Closed loop not measurable at these sizes (AV-grade rule, "
        "`sweeps/measurability.py`), left out of the closed-loop curves:",
        "",
    ]
    out += [f"- {h:g} h: {why}" for h, why in unmeasurable.items()]
    out.append("")
  for metric, curves in all_curves.items():
    title = scaling_curves.METRICS[metric]
    fitted = scaling_curves.fit_curves(curves, rng, draws)
    panels[title] = _figure_lines(curves, fitted)
    hours = next(iter(curves.values())).hours
    at_hours = sorted({REFERENCE_HOURS, float(hours.max())})
    entries = equivalent_rows(rows, curves, fitted, at_hours, budget_config)
    av_costs = None
    if budget_config is not None:
      av_costs = {
          at: sensor_budget.collection_cost(
              sensor_budget.Fleet(
                  (sensor_budget.AV_GRADE_PROFILE,), (1.0,), at
              ),
              budget_config,
          ).total_usd
          / at
          for at in at_hours
      }
    out += [f"## {title}", "", fits_table(curves, fitted), ""]
    if entries:
      out += [
          "Equivalent hours: the hours of each setting whose fit reaches the "
          "AV-grade fit's error at the AV-grade hours in the column, with "
          'the 95 % interval and the multiplier; "beyond the range '
          'measured" where that needs the fit outside the hours measured.',
          "",
          equivalent_table(entries, at_hours, av_costs),
          "",
      ]
    else:
      out += ["No AV-grade curve: no equivalent hours.", ""]
    payload["metrics"][metric] = {
        "title": title,
        "hours": hours,
        "settings": {
            curve.label: {
                "errors": fitted[p].errors,
                "error_low": fitted[p].error_low,
                "error_high": fitted[p].error_high,
                "seeds": curve.seeds,
                "fit": fitted[p].fit._asdict(),
                "fit_intervals": scaling.parameter_intervals(fitted[p].draws),
            }
            for p, curve in curves.items()
        },
        "equivalent_hours": {
            perception.label(): {
                f"{at:g}": {
                    **found[at]._asdict(),
                    "beyond_range": found[at].beyond_range,
                    "usd_per_av_hour": prices[at],
                    "fleet": fleet
                    and {
                        "names": fleet.names,
                        "proportions": fleet.proportions,
                    },
                }
                for at in at_hours
            }
            for perception, found, prices, fleet in entries
        },
    }
  figure = None
  if panels:
    figure = scaling_plots.plot_scaling(
        panels,
        os.path.join(out_dir, "figures", FIGURE),
        title="Error against training hours (log-log; fits a h^-b + c, "
        "95 % bands)",
    )
    out += [
        "## Figure",
        "",
        f"![{FIGURE}]({os.path.relpath(figure, out_dir)})",
        "",
    ]
  payload["figure"] = figure and os.path.relpath(figure, out_dir)
  text = "\n".join(out)
  os.makedirs(out_dir, exist_ok=True)
  with open(os.path.join(out_dir, "data_scaling.md"), "w") as f:
    f.write(text)
  report.write_json(payload, os.path.join(out_dir, "data_scaling.json"))
  return text
