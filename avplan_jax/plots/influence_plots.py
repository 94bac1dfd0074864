"""Figures of the agent-influence analysis: histograms and single samples.

The histograms show, per bin, the fraction of the agents observed in the bin that
are very / slightly influential (the study's "proportion of influential agents"),
with the number of agents per bin printed above the bars. A sample picture draws
the lanes, crosswalks, the ego and every agent box in the ego frame, agents
coloured by influence.
"""

from __future__ import annotations

import matplotlib
import numpy as np
from matplotlib import cm
from matplotlib import colors
from matplotlib import figure as mpl_figure
from matplotlib import patches

from avplan_jax import geometry
from avplan_jax.plots import eval_plots


def fraction_bars(ax, histogram: dict, num_bins: int):
  """Stacked bars of the very / slightly influential fractions per bin.

  Args:
    ax: the axes to draw on.
    histogram: `influence.agent_influence` histogram ("very_fraction",
      "slightly_fraction": (B,) lists, NaN for empty bins).
    num_bins: B.

  Returns:
    positions (B,), very (B,), slightly (B,) fractions and the upper bars.
  """
  very = np.nan_to_num(np.asarray(histogram["very_fraction"], np.float64))
  slightly = np.nan_to_num(
      np.asarray(histogram["slightly_fraction"], np.float64)
  )
  positions = np.arange(num_bins)
  ax.bar(positions, very, color="tab:red", label="very influential")
  bars = ax.bar(
      positions,
      slightly,
      bottom=very,
      color="tab:orange",
      label="slightly influential",
  )
  return positions, very, slightly, bars


def _fraction_bars(
    ax, histogram: dict, labels: list[str], title: str, legend: bool = False
):
  positions, _, _, bars = fraction_bars(ax, histogram, len(labels))
  ax.bar_label(bars, labels=[str(n) for n in histogram["agents"]], fontsize=7)
  ax.set_xticks(positions, labels, rotation=45, ha="right", fontsize=8)
  ax.set_title(title)
  if legend:
    ax.set_ylabel("fraction of agents")
    ax.legend(fontsize=8)


def distance_labels(edges: list[float]) -> list[str]:
  """ "0-10", "10-20", ..., ">=100" labels of distance bins with lower `edges`."""
  labels = [f"{a:g}-{b:g}" for a, b in zip(edges[:-1], edges[1:])]
  return labels + [f">={edges[-1]:g}"]


def bearing_labels(edges_deg: list[float]) -> list[str]:
  width = edges_deg[1] - edges_deg[0] if len(edges_deg) > 1 else 360.0
  return [f"{a:g}..{a + width:g}" for a in edges_deg]


def plot_influence_histograms(influence_metrics: dict, path: str) -> str:
  """Proportion of influential agents by distance, bearing and sector; PNG path."""
  fig = mpl_figure.Figure(figsize=(13, 3.8), layout="constrained")
  axes = fig.subplots(1, 3, gridspec_kw={"width_ratios": [4, 4, 1.5]})
  by_distance = influence_metrics["by_distance"]
  by_bearing = influence_metrics["by_bearing"]
  _fraction_bars(
      axes[0],
      by_distance,
      distance_labels(by_distance["edges"]),
      "by distance to ego [m]",
      legend=True,
  )
  _fraction_bars(
      axes[1],
      by_bearing,
      bearing_labels(by_bearing["edges"]),
      "by bearing [deg, 0 = ahead, + left]",
  )
  _fraction_bars(
      axes[2],
      influence_metrics["by_sector"],
      influence_metrics["by_sector"]["edges"],
      "by sector",
  )
  fig.suptitle(f"agent influence ({influence_metrics['num_agents']} agents)")
  return eval_plots.save_figure(fig, path)


def _draw_box(ax, pose, extent, **style):
  corners = np.asarray(
      geometry.box_corners(
          np.asarray(pose, np.float32), np.asarray(extent, np.float32)
      )
  )
  ax.add_patch(patches.Polygon(corners, closed=True, **style))


def plot_sample_influence(
    sample,
    influence,
    path: str,
    very_influential: float = 0.1,
    extent_m: tuple[float, float, float, float] = (-28.0, 84.0, -56.0, 56.0),
    title: str = "",
) -> str:
  """Picture of one sample with its agents coloured by influence; PNG path.

  Args:
    sample: unbatched `Sample` on the host (numpy leaves).
    influence: (N,) influence of each slot (`influence.agent_influence`).
    path: PNG file to write.
    very_influential: the colour scale saturates at 2x this value.
    extent_m: (x_min, x_max, y_min, y_max) drawn, ego frame [m] (default: the
      default raster's field of view).
    title: figure title.
  """
  influence = np.asarray(influence, np.float64)
  fig = mpl_figure.Figure(
      figsize=(8, 8 * (extent_m[3] - extent_m[2]) / (extent_m[1] - extent_m[0]))
  )
  ax = fig.add_subplot()
  lanes = sample.map
  for chunk in range(lanes.lane_valid.shape[0]):
    valid = np.asarray(lanes.lane_valid[chunk])
    for side in (lanes.lane_left, lanes.lane_right):
      points = np.asarray(side[chunk])[valid]
      ax.plot(points[:, 0], points[:, 1], color="0.7", lw=0.8)
  for cw in range(lanes.crosswalk_valid.shape[0]):
    points = np.asarray(lanes.crosswalk[cw])[
        np.asarray(lanes.crosswalk_valid[cw])
    ]
    if len(points) >= 3:
      ax.add_patch(patches.Polygon(points, closed=True, color="0.85", zorder=0))

  scale = colors.Normalize(vmin=0.0, vmax=2.0 * very_influential)
  colour_map = matplotlib.colormaps["plasma"]
  _draw_box(
      ax, (0.0, 0.0, 0.0), sample.ego_extent, color="tab:green", label="ego"
  )
  latest = np.argmax(np.asarray(sample.agent_valid), axis=-1)
  exists = np.asarray(sample.agent_valid).any(-1)
  for slot in np.flatnonzero(exists):
    frame = latest[slot]
    pose = (
        *np.asarray(sample.agent_xy[slot, frame]),
        float(sample.agent_yaw[slot, frame]),
    )
    _draw_box(
        ax,
        pose,
        sample.agent_extent[slot],
        facecolor=colour_map(scale(influence[slot])),
        edgecolor="k",
        lw=0.5,
    )
    if influence[slot] > very_influential:
      ax.annotate(
          f"{influence[slot]:.2f}",
          pose[:2],
          fontsize=7,
          xytext=(3, 3),
          textcoords="offset points",
      )
  fig.colorbar(
      cm.ScalarMappable(norm=scale, cmap=colour_map),
      ax=ax,
      label="influence",
      shrink=0.7,
  )
  ax.set_xlim(extent_m[0], extent_m[1])
  ax.set_ylim(extent_m[2], extent_m[3])
  ax.set_aspect("equal")
  ax.set_xlabel("x (ego forward) [m]")
  ax.set_ylabel("y (ego left) [m]")
  ax.set_title(title)
  return eval_plots.save_figure(fig, path)
