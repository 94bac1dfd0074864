"""The pictures an evaluation writes for a researcher to look at first.

Closed loop: GIFs of the worst scene and a few typical ones (the ego as the
planner drove it against the expert's path, `plots.rollout_plots`); open loop:
predicted against expert futures on a handful of frames spread over the
validation set, one PNG grid. On by default (`config.eval.pictures`).
"""

from __future__ import annotations

import os

import jax
import numpy as np

from avplan_jax import host_geometry
from avplan_jax.evaluation import policies
from avplan_jax.plots import rollout_plots

ANIMATION_FOLDER = "closed_loop_animations"
OPEN_LOOP_FIGURE = "open_loop_predictions.png"
TYPICAL_SCENES = 3
OPEN_LOOP_PANELS = 6
# Worse first: how a rollout stopped, then how far it strayed.
_STOP_SEVERITY = {"collision": 2, "off_reference": 1}


def wanted(config) -> bool:
  """Whether evaluation writes the pictures (`config.eval.pictures`; a run
  saved before the field existed reads configs/base.py's value,
  `train.run_config.load_run_config`)."""
  return bool(config.eval.pictures)


def chosen_scenes(records: list[dict], typical: int = TYPICAL_SCENES):
  """[(scene index, "worst" | "typical")]: the worst rollout, then the
  `typical` whose largest deviation from the expert path is nearest the median.

  Args:
    records: `closed_loop.scene_outcomes` records.
    typical: typical scenes wanted besides the worst.
  """
  if not records:
    return []

  def severity(r):
    return (_STOP_SEVERITY.get(r["stop_reason"], 0), r["max_deviation_m"])

  worst = max(records, key=severity)
  others = [r for r in records if r is not worst]
  median = np.median([r["max_deviation_m"] for r in records])
  others.sort(
      key=lambda r: (abs(r["max_deviation_m"] - median), r["scene_index"])
  )
  return [(worst["scene_index"], "worst")] + [
      (r["scene_index"], "typical") for r in others[:typical]
  ]


def animation_path(output_dir: str, scene_index: int, kind: str) -> str:
  return os.path.join(
      output_dir, ANIMATION_FOLDER, f"{kind}_scene_{scene_index}.gif"
  )


def write_closed_loop_animations(
    scene_batches, records, paths, start_frame: int, output_dir: str
) -> list[str]:
  """GIFs of the `chosen_scenes` of a closed-loop evaluation.

  Args:
    scene_batches: iterable of (scenes (S, ...), valid (S,)) batches holding the
      simulated scenes (read again: only the chosen ones are kept).
    records: the rollouts' `scene_outcomes` records.
    paths: {scene index: (n, 3) driven poses} (`closed_loop.simulate`).
    start_frame: the rollouts' start frame.
    output_dir: the GIFs go to its `ANIMATION_FOLDER`.

  Returns:
    The GIFs written, worst first.
  """
  chosen = dict(chosen_scenes(records))
  by_index = {r["scene_index"]: r for r in records}
  found = {}
  for scenes, valid in scene_batches:
    for i in np.flatnonzero(np.asarray(valid)):
      index = int(np.asarray(scenes.scene_index)[i])
      if index in chosen and index not in found:
        found[index] = jax.tree.map(lambda x, i=i: np.asarray(x)[i], scenes)
    if len(found) == len(chosen):
      break
  written = []
  for index, kind in chosen.items():
    if index not in found or index not in paths:
      continue
    record = by_index[index]
    title = (
        f"{kind} scene {index}: {record['stop_reason'].replace('_', ' ')} "
        f"after {record['steps']} steps"
    )
    written.append(
        rollout_plots.plot_closed_loop_drive(
            found[index],
            paths[index],
            start_frame,
            record["stop_reason"],
            title,
            animation_path(output_dir, index, kind),
        )
    )
  return written


def open_loop_panels(samples, predicted, valid, count: int = OPEN_LOOP_PANELS):
  """`rollout_plots.plot_open_loop_grid` panels of up to `count` valid samples
  of a batch (B, ...), evenly spread, with their (B, T, 3) predictions."""
  samples, predicted = jax.device_get((samples, predicted))
  kept = np.flatnonzero(np.asarray(valid))
  picks = (
      kept[np.unique(np.linspace(0, len(kept) - 1, count).round().astype(int))]
      if len(kept)
      else []
  )
  panels = []
  for i in picks:
    steps = np.asarray(samples.ego_future_valid[i], bool)
    agents = np.asarray(samples.agent_valid[i, :, 0], bool)
    panels.append(
        {
            "expert": np.asarray(samples.ego_future_xy[i])[steps],
            "predicted": np.asarray(predicted[i, :, :2])[steps],
            "agents": host_geometry.box_corners_np(
                np.asarray(samples.agent_xy[i, :, 0], np.float64)[agents],
                np.asarray(samples.agent_yaw[i, :, 0], np.float64)[agents],
                np.asarray(samples.agent_extent[i, :, 0], np.float64)[agents],
                np.asarray(samples.agent_extent[i, :, 1], np.float64)[agents],
            ),
            "title": f"scene {int(samples.scene_index[i])} "
            f"frame {int(samples.frame_index[i])}",
        }
    )
  return panels


def write_open_loop_figure(policy, batch, valid, output_dir: str) -> str:
  """The open-loop grid of a batch of samples spread over the set."""
  # `apply_policy`: the open loop's compilation at this batch shape.
  predicted = policies.apply_policy(policies.as_pytree(policy), batch)
  return rollout_plots.plot_open_loop_grid(
      open_loop_panels(batch, predicted, valid),
      os.path.join(output_dir, OPEN_LOOP_FIGURE),
  )
