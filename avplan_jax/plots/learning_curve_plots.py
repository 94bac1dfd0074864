"""Figures of a learning-curve sweep (matplotlib, no pyplot state).

Two kinds, both from plain arrays: a grid of line panels (`plot_line_grid`:
a metric against SGD steps or training hours, one line per value of the other
axis, one column per setting) and stacked survival panels
(`plot_survival_grid`: the share of closed-loop scenes still driving against
simulated time, the rest stacked by the reason they stopped).
"""

from __future__ import annotations

import math
from typing import Mapping, NamedTuple, Sequence

import numpy as np
from matplotlib import figure as mpl_figure
from matplotlib import ticker

from avplan_jax.plots import eval_plots


class Line(NamedTuple):
  """One line of a panel: values at x with an optional interval.

  Attributes:
    label: legend text.
    x, y: (n,) points; NaN y values are left out.
    low, high: (n,) interval bounds or None; NaN bounds draw no bar.
  """

  label: str
  x: Sequence[float]
  y: Sequence[float]
  low: Sequence[float] | None = None
  high: Sequence[float] | None = None


# Stack order bottom to top, with the colours of the closed-loop outcome bars.
SURVIVAL_BANDS = (
    ("driving", "driving", "tab:blue"),
    ("end", "reached its end", eval_plots.OUTCOME_COLOURS["completed"]),
    ("passive_rear", "hit from behind (reached)", "tab:olive"),
    (
        "off_reference",
        "off reference",
        eval_plots.OUTCOME_COLOURS["off reference"],
    ),
    ("collision", "collision", eval_plots.OUTCOME_COLOURS["front"]),
)


def _draw_line(ax, line: Line) -> None:
  x = np.asarray(line.x, np.float64)
  y = np.asarray(line.y, np.float64)
  keep = np.isfinite(y)
  (drawn,) = ax.plot(x[keep], y[keep], marker="o", label=line.label)
  if line.low is None or line.high is None:
    return
  low = np.asarray(line.low, np.float64)
  high = np.asarray(line.high, np.float64)
  bars = keep & np.isfinite(low) & np.isfinite(high)
  if bars.any():
    ax.errorbar(
        x[bars],
        y[bars],
        yerr=np.stack([y[bars] - low[bars], high[bars] - y[bars]]),
        fmt="none",
        ecolor=drawn.get_color(),
        capsize=3,
    )


def plot_line_grid(
    panels: Mapping[str, Mapping[str, Sequence[Line]]],
    path: str,
    xlabel: str,
    log_x: bool = True,
    y_limits: Mapping[str, tuple[float, float]] | None = None,
) -> str:
  """Rows of panels: {row label (the y axis): {column title: lines}}.

  Every row has the same columns (missing ones are left blank); x is on a
  log axis by default (step budgets and hours grow by factors); `y_limits`
  fixes a row's y range (e.g. counts from 0 to the scenes evaluated).
  Returns the absolute path of the PNG.
  """
  rows = list(panels)
  columns = list(dict.fromkeys(c for r in rows for c in panels[r]))
  if not rows or not columns:
    raise ValueError("plot_line_grid: nothing to draw")
  fig = mpl_figure.Figure(figsize=(4.5 * len(columns), 3.2 * len(rows)))
  axes = fig.subplots(len(rows), len(columns), squeeze=False)
  for i, row in enumerate(rows):
    for j, column in enumerate(columns):
      ax = axes[i][j]
      lines = panels[row].get(column, ())
      for line in lines:
        _draw_line(ax, line)
      if log_x:
        ax.set_xscale("log")
      # Ticks at the values tried (budgets and hours), not decades.
      tried = sorted({float(x) for line in lines for x in line.x})
      if tried:
        ax.set_xticks(tried, [f"{x:g}" for x in tried])
        ax.xaxis.set_minor_formatter(ticker.NullFormatter())
      ax.grid(alpha=0.3)
      if y_limits and row in y_limits:
        ax.set_ylim(*y_limits[row])
      ax.set_ylabel(row)
      if i == 0:
        ax.set_title(column)
      if i == len(rows) - 1:
        ax.set_xlabel(xlabel)
      if lines:
        ax.legend(fontsize="small")
  fig.tight_layout()
  return eval_plots.save_figure(fig, path)


def plot_survival_grid(
    panels: Mapping[str, Mapping[str, object | None]],
    path: str,
    title: str = "",
    mark_s: float | None = 5.0,
    columns: Sequence[str] | None = None,
) -> str:
  """Stacked survival panels: {row label: {column label: curve or None}}.

  A curve has the fields of `sweeps.survival.SurvivalCurve`: times_s,
  driving (T,), stopped {reason: (T,)} and scenes.
  Each panel stacks, bottom to top, the share still driving and the shares
  stopped by each reason (`SURVIVAL_BANDS`), so the bands fill [0, 1]; a
  dashed line marks `mark_s` seconds (the 5 s horizon). None draws "no
  per-scene data", a column a row lacks "not run". `columns` orders the
  columns (default: as first met). Returns the absolute path of the PNG.
  """
  rows = list(panels)
  if columns is None:
    columns = list(dict.fromkeys(c for r in rows for c in panels[r]))
  if not rows or not columns:
    raise ValueError("plot_survival_grid: nothing to draw")
  fig = mpl_figure.Figure(figsize=(3.6 * len(columns), 2.6 * len(rows) + 0.6))
  axes = fig.subplots(
      len(rows), len(columns), squeeze=False, sharex=True, sharey=True
  )
  for i, row in enumerate(rows):
    for j, column in enumerate(columns):
      ax = axes[i][j]
      panel = panels[row].get(column)
      if panel is None:
        ax.set_title(f"{row}, {column}", fontsize="small")
        ax.text(
            0.5,
            0.5,
            "no per-scene data" if column in panels[row] else "not run",
            ha="center",
            va="center",
            transform=ax.transAxes,
        )
        continue
      shares = [
          np.asarray(
              panel.driving if key == "driving" else panel.stopped.get(key, ()),
              np.float64,
          )
          for key, _, _ in SURVIVAL_BANDS
      ]
      times = np.asarray(panel.times_s, np.float64)
      shares = [s if s.size else np.zeros_like(times) for s in shares]
      # The last step's shares held a little past it, so scenes that stopped
      # at the very end (those that reached it) show as a band.
      if times.size:
        hold = max(0.03 * times[-1], 1e-3)
        times = np.append(times, times[-1] + hold)
        shares = [np.append(s, s[-1]) for s in shares]
      ax.stackplot(
          times,
          *shares,
          labels=[label for _, label, _ in SURVIVAL_BANDS],
          colors=[colour for _, _, colour in SURVIVAL_BANDS],
          step="post",
      )
      if mark_s is not None and math.isfinite(mark_s):
        ax.axvline(mark_s, color="k", linestyle="--", linewidth=0.8)
      ax.set_ylim(0.0, 1.0)
      ax.set_xlim(0.0, times[-1])
      ax.set_title(f"{row}, {column} ({panel.scenes} scenes)", fontsize="small")
      if i == len(rows) - 1:
        ax.set_xlabel("simulated time [s]")
      if j == 0:
        ax.set_ylabel("share of scenes")
  handles, labels = axes[0][0].get_legend_handles_labels()
  if not handles:
    for ax in axes.flat:
      handles, labels = ax.get_legend_handles_labels()
      if handles:
        break
  if handles:
    fig.legend(handles, labels, loc="lower center", ncol=len(SURVIVAL_BANDS))
  if title:
    fig.suptitle(title)
  fig.tight_layout(rect=(0.0, 0.05, 1.0, 1.0))
  return eval_plots.save_figure(fig, path)
