"""The sensor budget figure: cost against each metric, with the Pareto front.

One panel per metric: every costed cell (`sweeps.sensor_budget.Cell`) at its
collection cost (log axis) and metric estimate with its 95 % interval as an
error bar; the front drawn as a step line (a metric level is available from
its cost on), the budget as a vertical line.
"""

from __future__ import annotations

import os
from typing import Sequence

import numpy as np
from matplotlib import figure as mpl_figure

from avplan_jax.plots import sweep_figures
from avplan_jax.sweeps import sensor_budget


def draw_fronts(
    cells: Sequence[sensor_budget.Cell],
    metrics: Sequence[str],
    budget_usd: float,
    path: str,
) -> str:
  """Writes the figure to `path` (PNG) and returns its absolute path."""
  fig = mpl_figure.Figure(figsize=(5.5 * len(metrics), 4.2))
  axes = fig.subplots(1, len(metrics), squeeze=False)[0]
  for ax, metric in zip(axes, metrics):
    cost = np.array([c.cost.total_usd for c in cells])
    value = np.array([c.metrics[metric].estimate for c in cells])
    low = np.array([c.metrics[metric].low for c in cells])
    high = np.array([c.metrics[metric].high for c in cells])
    bounded = np.isfinite(low) & np.isfinite(high)
    err = np.where(bounded, [value - low, high - value], 0.0)
    ax.errorbar(
        cost,
        value,
        yerr=err,
        fmt="o",
        color="0.4",
        capsize=3,
        label="cells (95 %)",
    )
    for c, x, y in zip(cells, cost, value):
      ax.annotate(
          c.name, (x, y), fontsize=6, xytext=(3, 3), textcoords="offset points"
      )
    front = [s.cell for s in sensor_budget.front_steps(cells, metric)]
    if front:
      index = {c.name: i for i, c in enumerate(cells)}
      fx = cost[[index[n] for n in front]]
      fy = value[[index[n] for n in front]]
      ax.step(
          np.append(fx, fx[-1] * 1.5),
          np.append(fy, fy[-1]),
          where="post",
          color="tab:blue",
          label="Pareto front",
      )
      ax.plot(fx, fy, "o", color="tab:blue")
    if budget_usd > 0:
      ax.axvline(budget_usd, color="tab:red", linestyle="--", label="budget")
    ax.set_xscale("log")
    ax.set_xlabel("data collection cost [USD]")
    ax.set_ylabel(sweep_figures.METRIC_LABELS.get(metric, metric))
    ax.legend(fontsize=7)
  fig.tight_layout()
  os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
  fig.savefig(path, dpi=120)
  return os.path.abspath(path)
