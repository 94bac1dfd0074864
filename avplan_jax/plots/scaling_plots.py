"""Data-scaling figures: error against training hours on log-log axes, with fits.

From plain arrays (`ScalingLine`): per setting its measured points (seed mean
per size, with the bootstrap interval as bars), the fitted saturating power
law a h^-b + c over the hours measured and the pointwise band of the
bootstrap fits. One panel per metric, side by side.
"""

from __future__ import annotations

from typing import Mapping, NamedTuple, Sequence

import numpy as np
from matplotlib import figure as mpl_figure
from matplotlib import ticker

from avplan_jax.plots import eval_plots


class ScalingLine(NamedTuple):
  """One setting in one panel.

  Attributes:
    label: legend text (the fit's parameters appended by the caller).
    hours, errors: (K,) measured points; NaN errors are left out.
    low, high: (K,) bars (NaN: none).
    fit_hours: (M,) hours the fit is drawn at (empty: no fit).
    fit_errors, band_low, band_high: (M,) the fit and its band (NaN band: none).
  """

  label: str
  hours: Sequence[float]
  errors: Sequence[float]
  low: Sequence[float]
  high: Sequence[float]
  fit_hours: Sequence[float] = ()
  fit_errors: Sequence[float] = ()
  band_low: Sequence[float] = ()
  band_high: Sequence[float] = ()


def _draw(ax, line: ScalingLine) -> None:
  hours = np.asarray(line.hours, np.float64)
  errors = np.asarray(line.errors, np.float64)
  low = np.asarray(line.low, np.float64)
  high = np.asarray(line.high, np.float64)
  # Log axes: only positive values can be drawn.
  keep = np.isfinite(errors) & (errors > 0)
  (points,) = ax.plot(
      hours[keep], errors[keep], marker="o", linestyle="none", label=line.label
  )
  colour = points.get_color()
  bars = keep & np.isfinite(low) & np.isfinite(high) & (low > 0)
  if bars.any():
    ax.errorbar(
        hours[bars],
        errors[bars],
        yerr=np.stack([errors[bars] - low[bars], high[bars] - errors[bars]]),
        fmt="none",
        ecolor=colour,
        capsize=3,
    )
  fit_hours = np.asarray(line.fit_hours, np.float64)
  if not fit_hours.size:
    return
  ax.plot(fit_hours, np.asarray(line.fit_errors, np.float64), color=colour)
  band_low = np.asarray(line.band_low, np.float64)
  band_high = np.asarray(line.band_high, np.float64)
  if band_low.size and np.isfinite(band_low).all():
    ax.fill_between(fit_hours, band_low, band_high, color=colour, alpha=0.2)


def _limit_y(ax, lines: Sequence[ScalingLine]) -> None:
  """y range around the points and fits (a wide band is clipped, not
  allowed to squash them), with plain-number ticks; minor ticks labelled
  where the range is under a decade."""
  values = np.concatenate(
      [np.asarray(line.errors, np.float64) for line in lines]
      + [np.asarray(line.fit_errors, np.float64) for line in lines]
  )
  values = values[np.isfinite(values) & (values > 0)]
  if not values.size:
    return
  low, high = values.min() / 1.3, values.max() * 1.3
  ax.set_ylim(low, high)
  ax.yaxis.set_major_formatter(ticker.FormatStrFormatter("%g"))
  ax.yaxis.set_minor_formatter(
      ticker.FormatStrFormatter("%g")
      if high / low < 10
      else ticker.NullFormatter()
  )


def plot_scaling(
    panels: Mapping[str, Sequence[ScalingLine]], path: str, title: str = ""
) -> str:
  """Panels side by side: {y label (the metric): lines}, both axes log.

  Ticks on the x axis at the hours measured. Returns the PNG's absolute path.

  Raises:
    ValueError: no panel.
  """
  names = list(panels)
  if not names:
    raise ValueError("plot_scaling: nothing to draw")
  fig = mpl_figure.Figure(figsize=(5.2 * len(names), 4.2))
  axes = fig.subplots(1, len(names), squeeze=False)[0]
  for ax, name in zip(axes, names):
    lines = panels[name]
    for line in lines:
      _draw(ax, line)
    ax.set_xscale("log")
    ax.set_yscale("log")
    measured = sorted({float(h) for line in lines for h in line.hours})
    if measured:
      ax.set_xticks(measured, [f"{h:g}" for h in measured])
      ax.xaxis.set_minor_formatter(ticker.NullFormatter())
    _limit_y(ax, lines)
    ax.grid(alpha=0.3, which="both")
    ax.set_xlabel("training hours")
    ax.set_ylabel(name)
    if lines:
      ax.legend(fontsize="x-small")
  if title:
    fig.suptitle(title)
  fig.tight_layout()
  return eval_plots.save_figure(fig, path)
