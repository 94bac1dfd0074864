"""Figures of what is in datasets: the distributions `data.describe` counts.

One figure compares datasets (e.g. the synthetic world and real L5 data): the
kept agents' distance from the ego and bearing around its heading, and the ego's
speed, each as the share per bin so that datasets of any size overlay.
"""

from __future__ import annotations

import numpy as np
from matplotlib import figure as mpl_figure

from avplan_jax.plots import eval_plots

_PANELS = (
    (
        "distance",
        "distance_edges_m",
        "distance_counts",
        "kept agents: distance from the ego [m]",
    ),
    (
        "bearing",
        "bearing_edges_deg",
        "bearing_counts",
        "kept agents: bearing from the heading [deg] (+ left)",
    ),
    ("speed", "speed_edges_mps", "speed_counts", "ego speed [m/s]"),
)


def plot_distributions(summaries: dict[str, dict], path: str) -> str:
  """Step histograms (share per bin) of each summary's distributions; returns
  the PNG path.

  Args:
    summaries: {name: `describe.describe_source` summary} (each with its
      "distributions").
    path: PNG file to write.
  """
  fig = mpl_figure.Figure(figsize=(13, 3.6))
  axes = fig.subplots(1, len(_PANELS))
  for ax, (_, edges_key, counts_key, title) in zip(axes, _PANELS):
    for name, summary in summaries.items():
      distributions = summary["distributions"]
      edges = np.asarray(distributions[edges_key], np.float64)
      counts = np.asarray(distributions[counts_key], np.float64)
      share = counts / max(counts.sum(), 1.0)
      ax.stairs(share, edges, label=f"{name} (n={int(counts.sum()):,})")
    ax.set_xlabel(title)
    ax.set_ylabel("share per bin")
    ax.grid(alpha=0.3)
  axes[0].legend(fontsize=8)
  fig.tight_layout()
  return eval_plots.save_figure(fig, path)
