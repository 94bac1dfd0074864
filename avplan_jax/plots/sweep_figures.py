"""Figures of a sweep's results (matplotlib, no pyplot state), as in the study.

Every function takes the sweep's result rows (`results.read_rows`) and a PNG
path and returns the absolute path; cells are found by their config
(`run_groups`), values are means over seeds with their 95 % intervals as error
bars (`intervals.metric_interval`: scenes and seeds; exact Poisson for rates;
Wilson for influence fractions), a single-seed value without an interval is
marked "1 seed", and a NaN metric (e.g. closed loop skipped) is drawn as "n/a".
`write_all_figures(workdir)` draws whatever the rows allow into
WORKDIR/figures/ and skips the rest.
"""

from __future__ import annotations

import math
import os
from typing import Sequence

import matplotlib
import numpy as np
from matplotlib import colors
from matplotlib import figure as mpl_figure

from avplan_jax.data import structs
from avplan_jax.plots import eval_plots
from avplan_jax.plots import influence_plots
from avplan_jax.sweeps import intervals
from avplan_jax.sweeps import results
from avplan_jax.sweeps import run_groups
from avplan_jax.sweeps.intervals import Interval

METRIC_LABELS = {
    "ade": "ADE [m]",
    "fde": "FDE [m]",
    "collision_rate": "collision rate [per scene step]",
    "collision_rate_per_simulated_step": "collision rate [per simulated step]",
    "reactive_collision_rate": "collision rate, reactive agents [per scene step]",
    "off_reference_rate": "off-reference rate [per scene step]",
}
PANEL_METRICS = ("collision_rate", "ade")
# Fewest finite grid cells worth a heatmap (one cell shows no trend).
MIN_GRID_CELLS = 2


def _metric_label(metric: str) -> str:
  return METRIC_LABELS.get(metric, metric)


def cell_annotation(interval: Interval | None) -> str:
  """Heatmap text of one cell: "value\\n[low, high]" (3 significant digits,
  trailing zeros kept so 1.005 reads "1.00" beside "1.02", not "1"),
  "value\\n1 seed" without an interval, or "n/a"."""
  if interval is None or not math.isfinite(interval.estimate):
    return "n/a"
  if not interval.bounded:
    return f"{interval.estimate:#.3g}\n{interval.seeds} seed"
  return (
      f"{interval.estimate:#.3g}\n[{interval.low:#.3g}, {interval.high:#.3g}]"
  )


def error_bars(values: Sequence[Interval]) -> np.ndarray:
  """(2, n) asymmetric error bars (below, above) of intervals; 0 where unbounded."""
  return (
      np.array(
          [
              [v.estimate - v.low, v.high - v.estimate]
              if v.bounded
              else [0.0, 0.0]
              for v in values
          ]
      )
      .reshape(-1, 2)
      .T
  )


def group_interval(group, metric: str) -> Interval:
  return intervals.metric_interval(group.rows, metric)


def _mark_single_seed(ax, xs, values: Sequence[Interval]) -> None:
  for x, value in zip(xs, values):
    if math.isfinite(value.estimate) and not value.bounded:
      ax.annotate(
          f"{value.seeds} seed",
          (x, value.estimate),
          fontsize=6,
          textcoords="offset points",
          xytext=(0, 4),
          ha="center",
      )


# ---- Range x FoV heatmaps ---------------------------------------------------------


def plot_grid_heatmap(
    rows: Sequence[dict],
    metric: str,
    path: str,
    finetune: bool = False,
    title: str = "",
) -> str:
  """Range (rows: 20, 40, 60 m, full) x FoV (columns: 70..360°) heatmap; PNG path.

  Args:
    rows: result rows.
    metric: a `metrics` key ("ade", "collision_rate", ...).
    path: PNG file to write.
    finetune: draw the fine-tuned cells' final models instead of the plain ones.
    title: figure title (default: metric, hours and fine-tuning).
  """
  groups = run_groups.group_by_setting(rows)
  hours = run_groups.grid_hours(groups, finetune)
  cells = run_groups.grid_groups(groups, metric, finetune, hours)
  table = run_groups.grid_table(groups, metric, finetune, hours)
  finite = table[np.isfinite(table)]
  norm = (
      colors.Normalize(finite.min(), finite.max())
      if finite.size
      else colors.Normalize(0.0, 1.0)
  )
  colour_map = matplotlib.colormaps["YlOrRd"].with_extremes(bad="white")
  fig = mpl_figure.Figure(figsize=(5.6, 4.6), layout="constrained")
  ax = fig.add_subplot()
  image = ax.imshow(np.ma.masked_invalid(table), cmap=colour_map, norm=norm)
  for i, range_m in enumerate(run_groups.RANGES_M):
    for j, fov_deg in enumerate(run_groups.FOVS_DEG):
      value = table[i, j]
      dark = np.isfinite(value) and norm(value) > 0.6
      group = cells.get((range_m, fov_deg))
      ax.text(
          j,
          i,
          cell_annotation(group_interval(group, metric) if group else None),
          ha="center",
          va="center",
          fontsize=8,
          color="white" if dark else "black",
      )
  ax.set_xticks(
      range(len(run_groups.FOVS_DEG)), [f"{f:g}°" for f in run_groups.FOVS_DEG]
  )
  ax.set_yticks(
      range(len(run_groups.RANGES_M)),
      [run_groups.range_label(r) for r in run_groups.RANGES_M],
  )
  ax.set_xlabel("field of view (training data)")
  ax.set_ylabel("range (training data)")
  fig.colorbar(image, ax=ax, label=_metric_label(metric), shrink=0.8)
  hours_text = f"{hours:g} h" if hours is not None else "no cells"
  stage = " after fine-tuning" if finetune else ""
  ax.set_title(
      title
      or f"{_metric_label(metric)}{stage} ({hours_text}, mean over "
      "seeds [95 % interval])",
      fontsize=9,
  )
  return eval_plots.save_figure(fig, path)


# ---- Quantity vs quality ----------------------------------------------------------


def quantity_bars(comparison: run_groups.QuantityComparison, metric: str):
  """[(label, kind, Interval)] bars of the study's Fig. 1 for one metric.

  kind: "av_1x", "degraded_10x", "degraded_10x_ft" or "av_10x".
  """
  bars = [("AV-grade 1x", "av_1x", group_interval(comparison.av_1x, metric))]
  for perception, plain, finetuned in comparison.degraded:
    if plain is not None:
      bars.append(
          (
              f"{perception.label()} 10x",
              "degraded_10x",
              group_interval(plain, metric),
          )
      )
    if finetuned is not None:
      bars.append(
          (
              f"{perception.label()} 10x + FT",
              "degraded_10x_ft",
              group_interval(finetuned, metric),
          )
      )
  if comparison.av_10x is not None:
    bars.append(
        ("AV-grade 10x", "av_10x", group_interval(comparison.av_10x, metric))
    )
  return bars


BAR_COLOURS = {
    "av_1x": "tab:blue",
    "degraded_10x": "tab:orange",
    "degraded_10x_ft": "tab:green",
    "av_10x": "tab:gray",
}


def plot_quantity_bars(
    rows: Sequence[dict], path: str, metrics: Sequence[str] = PANEL_METRICS
) -> str:
  """1x AV-grade vs 10x degraded vs 10x degraded + FT (Fig. 1), one panel a metric.

  Raises:
    ValueError: the rows have no 1x AV-grade cell with degraded cells at 10x.
  """
  comparison = run_groups.quantity_comparison(run_groups.group_by_setting(rows))
  if comparison is None:
    raise ValueError(
        "plot_quantity_bars: the rows have no AV-grade cell with a "
        "degraded cell at ten times its training hours"
    )
  fig = mpl_figure.Figure(
      figsize=(5.5 * len(metrics), 4.2), layout="constrained"
  )
  axes = np.atleast_1d(fig.subplots(1, len(metrics)))
  for ax, metric in zip(axes, metrics):
    bars = quantity_bars(comparison, metric)
    positions = np.arange(len(bars))
    values = [b[2] for b in bars]
    heights = [v.estimate if math.isfinite(v.estimate) else 0.0 for v in values]
    ax.bar(
        positions,
        heights,
        yerr=error_bars(values),
        capsize=4,
        color=[BAR_COLOURS[b[1]] for b in bars],
    )
    for x, value in zip(positions, values):
      if not math.isfinite(value.estimate):
        ax.text(x, 0.0, "n/a", ha="center", va="bottom", fontsize=8)
    _mark_single_seed(ax, positions, values)
    ax.set_xticks(
        positions, [b[0] for b in bars], rotation=35, ha="right", fontsize=8
    )
    ax.set_ylabel(_metric_label(metric))
    ax.grid(axis="y", alpha=0.3)
  fig.suptitle(
      f"quantity vs quality: 1x = {comparison.hours_1x:g} h (mean over "
      "seeds, 95 % intervals)",
      fontsize=10,
  )
  return eval_plots.save_figure(fig, path)


def quantity_series(groups: dict) -> dict:
  """{(perception, finetune): [(hours, group)] by hours} worth a quantity line.

  Kept: AV-grade, the degraded perceptions of the quantity comparison, and any
  perception run at two or more training hours (a single grid cell is no line).
  """
  series: dict = {}
  for setting, group in groups.items():
    series.setdefault((setting.perception, setting.finetune), []).append(
        (setting.train_hours, group)
    )
  comparison = run_groups.quantity_comparison(groups)
  compared = {p for p, _, _ in comparison.degraded} if comparison else set()
  hours_per_perception: dict = {}
  for (perception, _), points in series.items():
    hours_per_perception.setdefault(perception, set()).update(
        h for h, _ in points
    )
  return {
      key: sorted(points, key=lambda p: p[0])
      for key, points in sorted(series.items())
      if key[0].is_av_grade
      or key[0] in compared
      or len(hours_per_perception[key[0]]) > 1
  }


def plot_quantity_lines(
    rows: Sequence[dict], path: str, metrics: Sequence[str] = PANEL_METRICS
) -> str:
  """Metric vs training hours, one line per perception (dashed: fine-tuned)."""
  series = quantity_series(run_groups.group_by_setting(rows))
  fig = mpl_figure.Figure(
      figsize=(5.5 * len(metrics), 4.0), layout="constrained"
  )
  axes = np.atleast_1d(fig.subplots(1, len(metrics)))
  colour_cycle = matplotlib.colormaps["tab10"]
  perceptions = sorted({p for p, _ in series})
  for ax, metric in zip(axes, metrics):
    for (perception, finetune), points in series.items():
      values = [group_interval(g, metric) for _, g in points]
      hours = [h for h, _ in points]
      colour = colour_cycle(perceptions.index(perception) % 10)
      _mark_single_seed(ax, hours, values)
      ax.errorbar(
          hours,
          [v.estimate for v in values],
          yerr=error_bars(values),
          marker="o",
          capsize=3,
          color=colour,
          linestyle="--" if finetune else "-",
          label=perception.label() + (" + FT" if finetune else ""),
      )
    ax.set_xscale("log")
    ax.set_xlabel("training data [h]")
    ax.set_ylabel(_metric_label(metric))
    ax.grid(alpha=0.3)
  fig.legend(
      *axes[0].get_legend_handles_labels(),
      loc="outside right upper",
      fontsize=7,
  )
  fig.suptitle(
      "quantity vs quality (mean over seeds, 95 % intervals)", fontsize=10
  )
  return eval_plots.save_figure(fig, path)


# ---- Geometric noise --------------------------------------------------------------


def geometric_lines(groups: dict, metric: str = "ade") -> dict:
  """{rotation_deg: [(iou, Interval)] by IoU} of the full-range, full-FoV cells.

  Uses the training hours of the noisy cells (the fewest, if several), without
  fine-tuning; the AV-grade cell is the IoU 1, rotation 0 point.
  """
  candidates = [
      s for s in groups if not s.finetune and s.perception.is_geometric_only
  ]
  noisy_hours = [
      s.train_hours for s in candidates if not s.perception.is_av_grade
  ]
  if not noisy_hours:
    return {}
  lines: dict = {}
  for setting in candidates:
    if setting.train_hours == min(noisy_hours):
      lines.setdefault(setting.perception.rotation_noise_deg, []).append(
          (setting.perception.iou, group_interval(groups[setting], metric))
      )
  return {rot: sorted(points) for rot, points in sorted(lines.items())}


def plot_geometric_noise(
    rows: Sequence[dict], path: str, metric: str = "ade"
) -> str:
  """Metric vs positional noise (IoU), one line per rotational noise level.

  Raises:
    ValueError: the rows have no cell with positional / rotational noise only.
  """
  lines = geometric_lines(run_groups.group_by_setting(rows), metric)
  if not lines:
    raise ValueError(
        "plot_geometric_noise: no cell with positional or rotational "
        "noise only (full range and FoV)"
    )
  fig = mpl_figure.Figure(figsize=(5, 3.8), layout="constrained")
  ax = fig.add_subplot()
  for rotation, points in lines.items():
    values = [p[1] for p in points]
    ax.errorbar(
        [p[0] for p in points],
        [v.estimate for v in values],
        yerr=error_bars(values),
        marker="o",
        capsize=3,
        label=f"rotational noise {rotation:g}°",
    )
    _mark_single_seed(ax, [p[0] for p in points], values)
  ax.invert_xaxis()  # noisier (lower IoU) to the right
  ax.set_xlabel("positional noise: IoU with the true box")
  ax.set_ylabel(_metric_label(metric))
  ax.grid(alpha=0.3)
  ax.legend(fontsize=8)
  ax.set_title(
      "geometric accuracy of the training tracks (95 % intervals)", fontsize=10
  )
  return eval_plots.save_figure(fig, path)


# ---- Influence ----------------------------------------------------------------------


def influence_groups(groups: dict) -> list:
  """Groups with influence metrics, AV-grade first."""
  with_influence = [
      g for g in groups.values() if any(r.get("influence") for r in g.rows)
  ]
  return sorted(
      with_influence,
      key=lambda g: (not g.setting.perception.is_av_grade, g.setting),
  )


def _fraction_bars(ax, histogram: dict, labels: list[str]) -> None:
  positions, very, slightly, _ = influence_plots.fraction_bars(
      ax, histogram, len(labels)
  )
  # Wilson 95 % interval of the influential (very + slightly) fraction per bin.
  agents = np.asarray(histogram["agents"], np.float64)
  influential = np.asarray(histogram["very"], np.float64) + np.asarray(
      histogram["slightly"], np.float64
  )
  bounds = np.array(
      [
          intervals.wilson_interval(k, n) if n > 0 else (0.0, 0.0)
          for k, n in zip(influential, agents)
      ]
  ).reshape(-1, 2)
  top = very + slightly
  ax.errorbar(
      positions,
      top,
      yerr=np.clip([top - bounds[:, 0], bounds[:, 1] - top], 0.0, None),
      fmt="none",
      ecolor="black",
      capsize=2,
      linewidth=0.8,
  )
  ax.set_xticks(positions, labels, rotation=60, ha="right", fontsize=7)
  ax.grid(axis="y", alpha=0.3)


def plot_influence_comparison(rows: Sequence[dict], path: str) -> str:
  """Proportion of influential agents by distance (top) and bearing (bottom).

  One column per cell with influence metrics (summed over its seeds), AV-grade
  first, so the 20 m and 270° models can be compared with it.

  Raises:
    ValueError: no row has influence metrics.
  """
  columns = influence_groups(run_groups.group_by_setting(rows))
  if not columns:
    raise ValueError("plot_influence_comparison: no row has influence metrics")
  fig = mpl_figure.Figure(
      figsize=(4.2 * len(columns), 6.0), layout="constrained"
  )
  axes = fig.subplots(2, len(columns), sharey="row", squeeze=False)
  for column, group in enumerate(columns):
    pooled = run_groups.pooled_influence(group.rows)
    distance, bearing = pooled["by_distance"], pooled["by_bearing"]
    _fraction_bars(
        axes[0, column],
        distance,
        influence_plots.distance_labels(distance["edges"]),
    )
    _fraction_bars(
        axes[1, column],
        bearing,
        influence_plots.bearing_labels(bearing["edges"]),
    )
    axes[0, column].set_title(
        f"{group.label} ({int(distance['agents'].sum())} agents, "
        f"{pooled['runs']} run(s))",
        fontsize=9,
    )
    axes[0, column].set_xlabel("distance to ego [m]", fontsize=8)
    axes[1, column].set_xlabel("bearing [deg, 0 = ahead, + left]", fontsize=8)
  for row in range(2):
    axes[row, 0].set_ylabel("fraction of agents")
  axes[0, 0].legend(fontsize=7)
  return eval_plots.save_figure(fig, path)


# ---- Per-step error ------------------------------------------------------------------


def step_curves(rows: Sequence[dict], cells: Sequence[str]) -> dict:
  """{cell: ((T,) mean, (T,) std)} of `curves.step_error` over each cell's seeds."""
  curves = {}
  for cell in cells:
    seeds = [
        np.asarray(r["curves"]["step_error"], np.float64)
        for r in rows
        if r["cell"] == cell and (r.get("curves") or {}).get("step_error")
    ]
    lengths = {s.shape for s in seeds}
    if len(lengths) > 1:
      raise ValueError(
          f"cell {cell!r}: curves.step_error lengths differ over seeds: "
          f"{sorted(lengths)}"
      )
    if seeds:
      stacked = np.stack(seeds)
      with np.errstate(invalid="ignore"):
        counts = np.isfinite(stacked).sum(0)
        mean = np.where(
            counts > 0, np.nansum(stacked, 0) / np.maximum(counts, 1), np.nan
        )
        std = np.sqrt(
            np.where(
                counts > 0,
                np.nansum((stacked - mean) ** 2, 0) / np.maximum(counts, 1),
                np.nan,
            )
        )
      curves[cell] = (mean, std)
  return curves


def select_curve_cells(rows: Sequence[dict], max_cells: int = 8) -> list[str]:
  """Cells worth a step-error curve: all if few, else AV-grade + best + worst ADE."""
  groups = run_groups.group_by_setting(rows)
  by_cell = {}
  for group in groups.values():
    for cell in group.cells:
      ade = run_groups.metric_stat(
          run_groups.metric_value(r, "ade")
          for r in group.rows
          if r["cell"] == cell
      )
      is_reference = (
          group.setting.perception.is_av_grade and not group.setting.finetune
      )
      by_cell[cell] = (ade.mean if ade.n else math.inf, is_reference)
  ranked = sorted(by_cell, key=lambda c: (by_cell[c][0], c))
  if len(ranked) <= max_cells:
    return ranked
  chosen = [c for c in ranked if by_cell[c][1]][: max_cells // 2]
  rest = [c for c in ranked if c not in chosen]
  free = max_cells - len(chosen)
  return chosen + rest[: free // 2] + rest[len(rest) - (free - free // 2) :]


def plot_step_curves(
    rows: Sequence[dict], cells: Sequence[str], path: str
) -> str:
  """Mean position error per future step of the given cells (± std over seeds).

  Raises:
    ValueError: none of the cells has a step-error curve.
  """
  curves = step_curves(rows, cells)
  if not curves:
    raise ValueError(
        f"plot_step_curves: no step_error curve for cells {list(cells)}"
    )
  fig = mpl_figure.Figure(figsize=(6, 4), layout="constrained")
  ax = fig.add_subplot()
  for cell, (mean, std) in curves.items():
    times = np.arange(1, mean.shape[0] + 1) / structs.FRAME_RATE_HZ
    (line,) = ax.plot(times, mean, marker="o", markersize=3, label=cell)
    ax.fill_between(
        times, mean - std, mean + std, color=line.get_color(), alpha=0.15
    )
  ax.set_xlabel("prediction horizon [s]")
  ax.set_ylabel("mean position error [m]")
  ax.set_ylim(bottom=0)
  ax.grid(alpha=0.3)
  ax.legend(fontsize=7)
  ax.set_title("open-loop error per step (mean ± std over seeds)", fontsize=10)
  return eval_plots.save_figure(fig, path)


# ---- Everything a workdir allows ------------------------------------------------------


def _finite_grid_cells(groups: dict, metric: str, finetune: bool) -> int:
  return int(np.isfinite(run_groups.grid_table(groups, metric, finetune)).sum())


def write_all_figures(workdir: str, out_dir: str | None = None) -> list[str]:
  """Draws every figure the rows of `workdir` allow into OUT_DIR/figures/.

  `out_dir` defaults to `workdir`; another folder leaves the sweep folder
  as it was (only its rows are read).

  Returns:
    The absolute paths written, in a fixed order (heatmaps, quantity bars and
    lines, geometric noise, influence, step curves).
  """
  rows = results.read_rows(workdir)
  groups = run_groups.group_by_setting(rows)
  folder = os.path.join(out_dir or workdir, "figures")
  paths = []
  for metric, finetune in (
      ("collision_rate", False),
      ("ade", False),
      ("ade", True),
  ):
    if _finite_grid_cells(groups, metric, finetune) >= MIN_GRID_CELLS:
      name = f"grid_{metric}{'_finetuned' if finetune else ''}.png"
      paths.append(
          plot_grid_heatmap(rows, metric, os.path.join(folder, name), finetune)
      )
  comparison = run_groups.quantity_comparison(groups)
  if comparison is not None:
    paths.append(
        plot_quantity_bars(rows, os.path.join(folder, "quantity_bars.png"))
    )
  if any(
      len(points) > 1 for points in quantity_series(groups).values()
  ):  # a line
    paths.append(
        plot_quantity_lines(rows, os.path.join(folder, "quantity_lines.png"))
    )
  if geometric_lines(groups):
    paths.append(
        plot_geometric_noise(rows, os.path.join(folder, "geometric_noise.png"))
    )
  if influence_groups(groups):
    paths.append(
        plot_influence_comparison(rows, os.path.join(folder, "influence.png"))
    )
  cells = select_curve_cells(rows)
  if step_curves(rows, cells):
    paths.append(
        plot_step_curves(rows, cells, os.path.join(folder, "step_error.png"))
    )
  return paths
