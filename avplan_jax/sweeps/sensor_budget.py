"""What a sensor fleet's data costs, the Pareto fronts of cost against the
planner's metrics, and a recommendation that says how sure it is.

Input: the result rows of a sensor sweep (configs/sweeps/sensor_mix.py;
`results.read_rows`). A cell's fleet and hours are read from each row's config
(`run_groups.setting_of`: `degrade.fleet`, `data.train_hours`); a row without
a fleet and with AV-grade degradation is the AV-grade logs, costed as
`AV_GRADE_PROFILE`; other rows (the study's range / FoV cuts, alone or under a
fleet) have no sensor cost and are left out.

The cost model: `collection_cost`; the fronts: `pareto_front`; how sure each
step of a front is: `front_steps`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

from avplan_jax.sweeps import intervals
from avplan_jax.sweeps import run_groups
from avplan_jax.sweeps.intervals import Interval

AV_GRADE_PROFILE = "av_lidar_suite"


@dataclasses.dataclass(frozen=True)
class Fleet:
  """What a cell's training data was recorded with."""

  names: tuple
  proportions: tuple
  train_hours: float

  def label(self) -> str:
    """E.g. "10 % av_lidar_suite + 90 % dashcam, 2 h"."""
    parts = [f"{100 * w:g} % {n}" for n, w in zip(self.names, self.proportions)]
    return " + ".join(parts) + f", {self.train_hours:g} h"


def row_fleet(row: dict) -> Fleet | None:
  """The fleet of a result row, or None for a row with no sensor cost."""
  perception = run_groups.setting_of(row).perception
  hours = run_groups.setting_of(row).train_hours
  if perception.fleet:
    names, shares = zip(*perception.fleet)
    cuts = perception._replace(fleet=())
    if cuts.is_av_grade:
      return Fleet(tuple(names), tuple(shares), hours)
    return None  # a fleet on top of the study's cuts has no defined cost
  if perception.is_av_grade:
    return Fleet((AV_GRADE_PROFILE,), (1.0,), hours)
  return None


@dataclasses.dataclass(frozen=True)
class Cost:
  """Collection cost of a fleet's data."""

  total_usd: float
  vehicles: dict  # profile -> vehicles needed
  fleet_hours: float


def collection_cost(fleet: Fleet, budget_config) -> Cost:
  """`Cost` of `fleet` under the cost model (below).

  Cost (configs/sensor_budget.py): profile p's share w_p of H hours, scaled by
  `hours_scale`, needs n_p = ceil(w_p H s / (vehicle_hours_per_day x
  collection_days)) vehicles, and costs n_p sensor_usd_per_vehicle_p + w_p H s
  driving_usd_per_hour_p.

  Raises:
    KeyError: a profile without costs in `budget_config.profiles`.
  """
  hours = fleet.train_hours * float(budget_config.hours_scale)
  per_vehicle = float(budget_config.vehicle_hours_per_day) * float(
      budget_config.collection_days
  )
  total, vehicles = 0.0, {}
  for name, share in zip(fleet.names, fleet.proportions):
    if name not in budget_config.profiles:
      raise KeyError(
          f"sensor budget: no cost for profile {name!r} (known: "
          f"{sorted(budget_config.profiles)})"
      )
    prices = budget_config.profiles[name]
    profile_hours = share * hours
    count = (
        math.ceil(profile_hours / per_vehicle - 1e-9) if profile_hours else 0
    )
    vehicles[name] = count
    total += count * float(
        prices.sensor_usd_per_vehicle
    ) + profile_hours * float(prices.driving_usd_per_hour)
  return Cost(total, vehicles, hours)


def usd_per_av_equivalent_hour(
    fleet: Fleet, equivalent_hours: float, av_hours: float, budget_config
) -> float:
  """What the data of `fleet` that matches `av_hours` of AV-grade data costs,
  per AV-grade hour: `collection_cost` of its `equivalent_hours` (from the
  data-scaling fits) / `av_hours`. inf where no amount matches (inf hours),
  NaN where unknown."""
  if math.isnan(equivalent_hours):
    return math.nan
  if math.isinf(equivalent_hours):
    return math.inf
  cost = collection_cost(
      dataclasses.replace(fleet, train_hours=equivalent_hours), budget_config
  )
  return cost.total_usd / av_hours


def av_equivalent_lines(scaling_payload: dict, budget_config) -> list[str]:
  """Markdown of the cost per AV-equivalent hour of each sensor fleet of a
  data-scaling report (its data_scaling.json: val ADE's equivalent hours
  and each setting's fleet), priced by `budget_config`; [] without one.

  The equivalent hours' interval maps through the cost, which grows with the
  hours.
  """
  entries = (
      scaling_payload.get("metrics", {}).get("ade", {}).get("equivalent_hours")
  ) or {}
  lines = []
  for label, by_hours in entries.items():
    for at, found in by_hours.items():
      fleet = found.get("fleet")
      if not fleet:
        continue
      f = Fleet(tuple(fleet["names"]), tuple(fleet["proportions"]), 0.0)
      at_hours = float(at)
      low, estimate, high = (
          usd_per_av_equivalent_hour(f, found[k], at_hours, budget_config)
          for k in ("low", "hours", "high")
      )
      beyond = (
          " (beyond the range measured)" if found.get("beyond_range") else ""
      )
      lines.append(
          f"{label}: {found['hours']:.3g} h match {at_hours:g} h of AV-grade "
          f"data{beyond}: {_price(estimate)} [{_price(low)}, "
          f"{_price(high)}] per AV-equivalent hour"
      )
  return lines


def pareto_front(costs: Sequence[float], values: Sequence[float]) -> list[int]:
  """Indices of the non-dominated points (both lower is better), by cost.

  A point with a NaN value is never on the front. Equal points are all kept.

  Front: a cell is on the front of a metric (lower is better) when no other cell
  costs at most as much and scores at most as much, one of them strictly
  (`pareto_front`, on the estimates: the mean over seeds).
  """
  points = [
      (c, v, i)
      for i, (c, v) in enumerate(zip(costs, values))
      if math.isfinite(c) and math.isfinite(v)
  ]
  front = []
  for c, v, i in points:
    dominated = any(
        c2 <= c and v2 <= v and (c2 < c or v2 < v) for c2, v2, _ in points
    )
    if not dominated:
      front.append((c, v, i))
  return [i for _, _, i in sorted(front)]


@dataclasses.dataclass(frozen=True)
class Cell:
  """One sweep cell with its fleet, cost and metric intervals."""

  name: str
  fleet: Fleet
  cost: Cost
  rows: tuple
  metrics: dict  # metric -> Interval


def cells_of(
    rows: Sequence[dict], budget_config
) -> tuple[list[Cell], list[str]]:
  """Costed cells of the rows, and the names of cells left out (no fleet)."""
  grouped: dict[str, list[dict]] = {}
  for row in rows:
    grouped.setdefault(row["cell"], []).append(row)
  cells, skipped = [], []
  for name, cell_rows in sorted(grouped.items()):
    fleet = row_fleet(cell_rows[0])
    if fleet is None:
      skipped.append(name)
      continue
    cells.append(
        Cell(
            name,
            fleet,
            collection_cost(fleet, budget_config),
            tuple(cell_rows),
            {
                m: intervals.metric_interval(cell_rows, m)
                for m in budget_config.metrics
            },
        )
    )
  return cells, skipped


@dataclasses.dataclass(frozen=True)
class Step:
  """A front point against the next cheaper one on the same front."""

  cell: str
  cheaper: str | None
  difference: Interval  # this cell's metric minus the cheaper one's

  @property
  def verdict(self) -> str:
    if self.cheaper is None:
      return "cheapest"
    if not self.difference.bounded:
      return "unmeasured"
    return "resolved" if self.difference.sign() != 0 else "inconclusive"


def front_steps(cells: Sequence[Cell], metric: str) -> list[Step]:
  """The front of `metric`, cheapest first, each point with its `Step`.

  Certainty: each front point is compared with the next cheaper front point by
  the 95 % interval of their difference (`intervals.contrast_interval`: a paired
  scene bootstrap and the seed noise): "resolved" when it excludes 0,
  "inconclusive" when it holds 0 (the cheaper point may be as good),
  "unmeasured" when no noise could be measured (one seed, no per-scene data).
  """
  front = pareto_front(
      [c.cost.total_usd for c in cells],
      [c.metrics[metric].estimate for c in cells],
  )
  steps, previous = [], None
  for index in front:
    cell = cells[index]
    if previous is None:
      difference = intervals.NO_VALUE
    else:
      difference = intervals.contrast_interval(
          [intervals.Term(1.0, cell.rows), intervals.Term(-1.0, previous.rows)],
          metric,
      )
    steps.append(
        Step(cell.name, previous.name if previous else None, difference)
    )
    previous = cell
  return steps


def affordable(cells: Sequence[Cell], budget_usd: float) -> list[Cell]:
  """Cells within the budget (all of them when the budget is <= 0)."""
  if budget_usd <= 0:
    return list(cells)
  return [c for c in cells if c.cost.total_usd <= budget_usd]


def _usd(value: float) -> str:
  return f"USD {value:,.0f}"


def _price(value: float) -> str:
  """`_usd`, "n/a" for NaN, "inf" where no amount of data suffices."""
  if math.isnan(value):
    return "n/a"
  return "inf" if math.isinf(value) else _usd(value)


def recommendation(
    cells: Sequence[Cell], metrics: Sequence[str], budget_usd: float
) -> tuple[str, str]:
  """(certainty, one paragraph) for the cells within the budget.

  The pick is the best affordable front point of the first metric; for each
  metric it says whether that point beats the next cheaper front point
  (resolved), may be no better (inconclusive: the paragraph then names the
  cheaper choice), or could not be tested (unmeasured). Certainty is
  "confident" when every metric is resolved or the pick is the cheapest
  point, else "inconclusive" or "unmeasured".
  """
  within = affordable(cells, budget_usd)
  budget_text = (
      f"within {_usd(budget_usd)}" if budget_usd > 0 else "at any cost"
  )
  if not within:
    return "unmeasured", (
        f"No cell of the sweep costs {budget_text}; raise "
        "the budget or add cheaper cells."
    )
  by_name = {c.name: c for c in within}
  steps = front_steps(within, metrics[0])
  pick = by_name[steps[-1].cell]
  sentences = [
      f"{budget_text.capitalize()}, the lowest {metrics[0]} comes from "
      f"{pick.name} ({pick.fleet.label()}; {_usd(pick.cost.total_usd)}, "
      + ", ".join(f"{n} x {k}" for k, n in pick.cost.vehicles.items())
      + f" vehicles, {pick.cost.fleet_hours:g} fleet hours)."
  ]
  verdicts = []
  for metric in metrics:
    metric_steps = {s.cell: s for s in front_steps(within, metric)}
    step = metric_steps.get(pick.name)
    value = pick.metrics[metric]
    if step is None:
      verdicts.append("inconclusive")
      sentences.append(
          f"On {metric} ({value.estimate:.4g}) it is not on the "
          "front: a cheaper cell scores as well or better."
      )
      continue
    verdicts.append(step.verdict if step.verdict != "cheapest" else "resolved")
    if step.verdict == "cheapest":
      sentences.append(
          f"On {metric} ({value.estimate:.4g}) it is also the "
          "cheapest point of the front."
      )
    else:
      d = step.difference
      detail = (
          f"{d.estimate:+.3g} [{d.low:+.3g}, {d.high:+.3g}] against "
          f"{step.cheaper}"
          if d.bounded
          else f"against {step.cheaper}"
      )
      meaning = {
          "resolved": "a real improvement for the extra cost",
          "inconclusive": (
              f"within the noise, so the cheaper {step.cheaper} "
              "may do as well"
          ),
          "unmeasured": "with no interval (one seed and no per-scene data)",
      }[step.verdict]
      sentences.append(f"On {metric} its difference is {detail}: {meaning}.")
  if "unmeasured" in verdicts:
    certainty = "unmeasured"
  elif "inconclusive" in verdicts:
    certainty = "inconclusive"
  else:
    certainty = "confident"
  sentences.append(
      f"Certainty: {certainty} (95 % intervals over scenes and "
      "seeds; the cost model is an assumption, "
      "configs/sensor_budget.py)."
  )
  return certainty, " ".join(sentences)


def report_markdown(
    cells: Sequence[Cell],
    skipped: Sequence[str],
    metrics: Sequence[str],
    budget_usd: float,
    figure: str | None,
) -> tuple[str, dict]:
  """(report.md text, JSON payload) of the budget analysis."""
  fronts = {m: front_steps(cells, m) for m in metrics}
  certainty, paragraph = recommendation(cells, metrics, budget_usd)
  lines = ["# Sensor budget", "", paragraph, ""]
  if figure:
    lines += [f"![Pareto fronts]({figure})", ""]
  header = (
      "| cell | fleet | cost | vehicles | "
      + " | ".join(f"{m} [95 %] | front" for m in metrics)
      + " |"
  )
  lines += [header, "|" + " --- |" * (4 + 2 * len(metrics))]
  for cell in sorted(cells, key=lambda c: c.cost.total_usd):
    parts = [
        cell.name,
        cell.fleet.label(),
        _usd(cell.cost.total_usd),
        ", ".join(f"{k} {n}" for k, n in cell.cost.vehicles.items()),
    ]
    for m in metrics:
      v = cell.metrics[m]
      bounds = (
          f" [{v.low:.4g}, {v.high:.4g}]" if v.bounded else " (no interval)"
      )
      on = {s.cell: s for s in fronts[m]}.get(cell.name)
      parts += [f"{v.estimate:.4g}{bounds}", on.verdict if on else ""]
    lines.append("| " + " | ".join(parts) + " |")
  if skipped:
    lines += ["", "Left out (no sensor cost): " + ", ".join(skipped)]
  payload = {
      "certainty": certainty,
      "recommendation": paragraph,
      "budget_usd": budget_usd,
      "skipped": list(skipped),
      "cells": [
          {
              "cell": c.name,
              "fleet": c.fleet.label(),
              "cost_usd": c.cost.total_usd,
              "vehicles": c.cost.vehicles,
              "fleet_hours": c.cost.fleet_hours,
              "metrics": {m: c.metrics[m]._asdict() for m in metrics},
          }
          for c in cells
      ],
      "fronts": {
          m: [
              {
                  "cell": s.cell,
                  "cheaper": s.cheaper,
                  "verdict": s.verdict,
                  "difference": s.difference._asdict(),
              }
              for s in steps
          ]
          for m, steps in fronts.items()
      },
  }
  return "\n".join(lines) + "\n", payload
