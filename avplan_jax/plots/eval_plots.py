"""Figures of the open- and closed-loop metrics (matplotlib, no pyplot state).

Figures are built on `matplotlib.figure.Figure` directly, so plotting works
without a display and never touches a global figure registry.
"""

from __future__ import annotations

import os

import numpy as np
from matplotlib import figure as mpl_figure

from avplan_jax.data import structs

OUTCOME_COLOURS = {
    "completed": "tab:green",
    "front": "tab:red",
    "side": "tab:orange",
    "rear": "tab:purple",
    "off reference": "tab:gray",
}


def save_figure(fig: mpl_figure.Figure, path: str) -> str:
  """Writes `fig` to `path` (folders created); returns the absolute path."""
  path = os.path.abspath(path)
  os.makedirs(os.path.dirname(path), exist_ok=True)
  fig.savefig(path, dpi=120, bbox_inches="tight")
  return path


def plot_step_error(
    open_loop_metrics: dict,
    path: str,
    frame_rate_hz: float = structs.FRAME_RATE_HZ,
    label: str = "",
) -> str:
  """Line plot of the mean position error per future step; returns the path.

  Args:
    open_loop_metrics: `open_loop.open_loop_metrics` dict ("step_error", "ade").
    path: PNG file to write.
    frame_rate_hz: converts steps to seconds on the x axis.
    label: legend label (e.g. the run's name).
  """
  error = np.asarray(open_loop_metrics["step_error"], np.float64)
  times = np.arange(1, error.shape[0] + 1) / frame_rate_hz
  fig = mpl_figure.Figure(figsize=(5, 3.5))
  ax = fig.add_subplot()
  ax.plot(
      times,
      error,
      marker="o",
      label=f"{label} ADE {open_loop_metrics['ade']:.3f} m".strip(),
  )
  ax.set_xlabel("prediction horizon [s]")
  ax.set_ylabel("mean position error [m]")
  ax.set_ylim(bottom=0)
  ax.grid(alpha=0.3)
  ax.legend()
  ax.set_title(f"open loop ({open_loop_metrics['num_samples']} samples)")
  return save_figure(fig, path)


def outcome_counts(closed_loop_metrics: dict) -> dict[str, int]:
  """Scene counts per outcome, in `OUTCOME_COLOURS` order."""
  return {
      "completed": closed_loop_metrics["completed"],
      "front": closed_loop_metrics["collisions_front"],
      "side": closed_loop_metrics["collisions_side"],
      "rear": closed_loop_metrics["collisions_rear"],
      "off reference": closed_loop_metrics["off_reference"],
  }


def plot_closed_loop_outcomes(closed_loop_metrics: dict, path: str) -> str:
  """Bars of how the simulated scenes ended, collision rate in the title."""
  counts = outcome_counts(closed_loop_metrics)
  fig = mpl_figure.Figure(figsize=(5.5, 3.5))
  ax = fig.add_subplot()
  names = list(counts)
  bars = ax.bar(
      names,
      [counts[n] for n in names],
      color=[OUTCOME_COLOURS[n] for n in names],
  )
  ax.bar_label(bars)
  ax.set_ylabel("scenes")
  rate = closed_loop_metrics["collision_rate"]
  ax.set_title(
      f"closed loop: {closed_loop_metrics['num_scenes']} scenes, "
      f"{closed_loop_metrics['scene_steps']} scene steps, collisions per scene "
      f"step {rate:.2e}",
      fontsize="medium",
  )
  return save_figure(fig, path)
