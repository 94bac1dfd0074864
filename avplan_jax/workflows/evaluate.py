"""Evaluating a saved checkpoint: open loop, closed loop and agent influence.

`evaluate_checkpoint(workdir, step, data_path)` reads what a training run left in
its workdir (`config.json`, `checkpoints/`, see `avplan_jax.train.loop`), rebuilds
the planner from that config, restores its weights and evaluates it on the
validation set, always on AV-grade input (no degradation, no perturbation; open
loop on every `eval.open_loop_frame_stride`-th validation frame, whatever the
training `frame_stride`; closed loop over whole scenes). It writes, under
`{workdir}/eval/step_{step}/` unless told otherwise:

  metrics.json            every metric, nested (NaN written as NaN)
  metrics.csv             the same, flattened to "metric,value" rows
  step_error.csv          the open-loop error per future step
  closed_loop_scenes.csv  one row per simulated scene (stop reason, step, ...);
                          closed_loop_scenes_reactive.csv beside it when
                          `eval.closed_loop_agents` is "both"
  step_error.png, closed_loop_outcomes.png, influence_histograms.png,
  influence_samples/*.png (the most influenced samples)
  open_loop_predictions.png, closed_loop_animations/{worst,typical}_scene_N.gif
                          with `eval.pictures` (`eval_pictures`; default on)
"""

from __future__ import annotations

import os
from typing import Optional

import jax
import ml_collections
import numpy as np

from avplan_jax import config_overrides
from avplan_jax.data import loader
from avplan_jax.data import tfds_builders
from avplan_jax.evaluation import closed_loop
from avplan_jax.evaluation import influence
from avplan_jax.evaluation import open_loop
from avplan_jax.evaluation import policies
from avplan_jax.evaluation import report
from avplan_jax.model import planner
from avplan_jax.pipeline.raster import rasterize
from avplan_jax.train import checkpoint
from avplan_jax.train import loop
from avplan_jax.train import run_config
from avplan_jax.train import state as state_lib
from avplan_jax.workflows import provision

EVAL_FOLDER = "eval"
INFLUENCE_PICTURES = 4  # the most influenced samples are drawn


# The config a training run saved (kept here: evaluation callers use this name).
load_run_config = run_config.load_run_config


def evaluation_config(
    config, data_path: Optional[str], overrides: Optional[dict] = None
) -> ml_collections.ConfigDict:
  """The run's config as evaluation uses it: `data_path` (an L5-layout
  dataset: real L5 or synthetic) as the validation set if given, the caller's
  `overrides` ({"eval.influence": True, ...}), and the validation frames every
  `eval.open_loop_frame_stride` (1: every frame)."""
  changes = {}
  if data_path:
    changes.update({"data.source": "l5", "data.val_path": os.fspath(data_path)})
  changes.update(overrides or {})
  config = config_overrides.apply_overrides(config, changes, where="evaluation")
  stride = config.eval.open_loop_frame_stride
  if stride < 1:
    raise ValueError(
        f"config.eval.open_loop_frame_stride must be >= 1, got {stride}"
    )
  return config_overrides.apply_overrides(
      config, {"data.frame_stride": stride}, where="evaluation"
  )


def _shape_mismatches(restored, template) -> list[str]:
  """Leaves whose shape differs between two pytrees of the same structure."""
  found = []
  flat_restored = dict(jax.tree_util.tree_flatten_with_path(restored)[0])
  for path, leaf in jax.tree_util.tree_flatten_with_path(template)[0]:
    got = flat_restored.get(path)
    if got is None or tuple(np.shape(got)) != tuple(leaf.shape):
      found.append(
          f"{jax.tree_util.keystr(path)}: checkpoint "
          f"{None if got is None else tuple(np.shape(got))}, config "
          f"{tuple(leaf.shape)}"
      )
  return found


def restore_model(config, workdir: str, step: Optional[int] = None):
  """The planner of `config` with the weights of checkpoint `step` (default latest).

  Returns:
    (model, variables {"params", "batch_stats"}, raster params, step restored).

  Raises:
    FileNotFoundError: no checkpoint folder, no checkpoint, or not that step.
    checkpoint.DamagedCheckpointError: a file of the checkpoint is broken.
    ValueError: a checkpoint that cannot be restored as, or whose shapes do
      not match, the model the config describes (naming the checkpoint's
      path).
  """
  directory = loop.checkpoint_dir(workdir)
  if not os.path.isdir(directory):
    raise FileNotFoundError(f"{directory}: no checkpoint folder in {workdir}")
  steps = checkpoint.complete_steps(directory)
  if not steps:
    raise FileNotFoundError(f"{directory}: holds no complete checkpoint")
  step = steps[-1] if step is None else int(step)
  if step not in steps:
    raise FileNotFoundError(
        f"{directory}: no checkpoint of step {step}; available: {steps}"
    )
  where = os.path.join(directory, str(step))

  model = planner.planner_from_config(config)
  raster_params = rasterize.RasterParams.from_config(config.raster)
  width, height = raster_params.raster_size
  raster_shape = (1, height, width, rasterize.num_channels(raster_params))
  template = jax.eval_shape(
      lambda: state_lib.init_variables(model, jax.random.key(0), raster_shape)
  )
  described = (
      f"the model of the config (model.name={config.model.name!r}, "
      f"model.width={config.model.width}, rasters (H, W, C) = "
      f"{raster_shape[1:]})"
  )
  try:
    variables = checkpoint.restore_variables(directory, template, step)
  except (FileNotFoundError, checkpoint.DamagedCheckpointError):
    raise  # they name the checkpoint already; "as the model" would mislead
  except Exception as e:  # orbax raises many kinds; the path is what matters
    raise ValueError(
        f"{where}: cannot restore it as {described}: "
        f"{type(e).__name__}: {e}"
    ) from e
  # Orbax restores whatever shapes were saved, so a mismatch is caught here.
  mismatches = _shape_mismatches(variables, template)
  if mismatches:
    raise ValueError(
        f"{where} does not match {described} ({len(mismatches)} arrays differ): "
        + "; ".join(mismatches[:4])
    )
  return model, variables, raster_params, step


def _influence_batches(config):
  """Evaluation batches of `config.eval.influence_samples` validation samples,
  evenly spaced over the set (so many scenes are represented)."""
  return _spread_batches(config, config.eval.influence_samples)


def _spread_batches(config, count: int):
  """Evaluation batches of `count` validation samples evenly spaced over the
  set."""
  records = tfds_builders.open_samples(
      tfds_builders.build_sample_records(
          provision.scene_source(config, "val"), config.data
      )
  )
  count = min(count, len(records))
  indices = np.unique(
      np.linspace(0, len(records) - 1, count).round().astype(int)
  )
  return loader.eval_loader(records, config, indices=indices)


def raster_extent_m(raster_params) -> tuple[float, float, float, float]:
  """(x_min, x_max, y_min, y_max) [m] of the ego-frame area a raster shows."""
  (width, height), (cx, cy) = (
      raster_params.raster_size,
      raster_params.ego_center,
  )
  size = raster_params.pixel_size
  return (
      -cx * width * size,
      (1 - cx) * width * size,
      -cy * height * size,
      (1 - cy) * height * size,
  )


def evaluate_policy(
    policy, config, output_dir: str, header: Optional[dict] = None
) -> dict:
  """Runs the evaluations `config.eval` enables and writes all outputs.

  Args:
    policy: batched samples -> (B, T, 3) (see `policies`).
    config: evaluation config (`evaluation_config`).
    output_dir: folder for metrics files and figures (created).
    header: entries put first in the metrics (e.g. the checkpoint step).

  Returns:
    header + {"open_loop": ..., "closed_loop": ..., "influence": ...} for the
    parts `config.eval` enables.
  """
  # The figures' modules are imported here, not at the top: matplotlib costs
  # ~0.5 s of CPU, which every command importing this module (evaluate, sweep,
  # study, rerun_row) would pay at start-up, also when it stops on a bad flag.
  # pylint: disable=import-outside-toplevel
  from avplan_jax.plots import eval_pictures
  from avplan_jax.plots import eval_plots
  from avplan_jax.plots import influence_plots

  # pylint: enable=import-outside-toplevel
  metrics = dict(header or {})
  if config.eval.open_loop:
    batches = provision.validation_batches(config)
    metrics["open_loop"] = open_loop.evaluate_open_loop(
        policy,
        ((b.data, b.valid) for b in batches.epoch(0)),
        num_batches=batches.steps_per_epoch,
    )
    report.write_table_csv(
        report.step_error_rows(metrics["open_loop"]),
        os.path.join(output_dir, "step_error.csv"),
    )
    eval_plots.plot_step_error(
        metrics["open_loop"], os.path.join(output_dir, "step_error.png")
    )
    if eval_pictures.wanted(config):
      spread = _spread_batches(config, eval_pictures.OPEN_LOOP_PANELS)
      first = next(iter(spread.epoch(0)))
      eval_pictures.write_open_loop_figure(
          policy, first.data, first.valid, output_dir
      )
  if config.eval.closed_loop:
    scenes = provision.validation_scenes(config)
    first = next(iter(scenes.epoch(0))).data
    params = closed_loop.ClosedLoopParams.from_config(
        config, first.ego_yaw.shape[-1], reactive=True
    )
    paths = {}
    outcomes, metrics["closed_loop"] = closed_loop.simulate_agent_modes(
        policy,
        lambda: ((b.data, b.valid) for b in scenes.epoch(0)),
        params,
        closed_loop.agent_modes(config.eval),
        num_batches=scenes.steps_per_epoch,
        paths=paths,
    )
    if eval_pictures.wanted(config):
      # The first agent mode's drives: the one the headline metrics describe.
      mode = next(iter(outcomes))
      eval_pictures.write_closed_loop_animations(
          ((b.data, b.valid) for b in scenes.epoch(0)),
          outcomes[mode],
          paths[mode],
          params.start_frame,
          output_dir,
      )
    # Per-scene counts: the sweep's intervals resample scenes (sweeps/intervals.py);
    # a second agent mode's counts carry its metric prefix ("reactive_").
    per_scene = {}
    for i, (mode, records) in enumerate(outcomes.items()):
      name = (
          "closed_loop_scenes.csv"
          if i == 0
          else f"closed_loop_scenes_{mode}.csv"
      )
      report.write_table_csv(records, os.path.join(output_dir, name))
      prefix = "" if i == 0 else f"{mode}_"
      per_scene.update(
          {
              key if key == "scene_index" else prefix + key: value
              for key, value in closed_loop.per_scene_counts(records).items()
          }
      )
    metrics["closed_loop"]["per_scene"] = per_scene
    eval_plots.plot_closed_loop_outcomes(
        metrics["closed_loop"],
        os.path.join(output_dir, "closed_loop_outcomes.png"),
    )
  if config.eval.influence:
    params = influence.InfluenceParams.from_config(config.eval)
    batches = _influence_batches(config)
    metrics["influence"], examples = influence.evaluate_influence(
        policy,
        ((b.data, b.valid) for b in batches.epoch(0)),
        params,
        num_batches=batches.steps_per_epoch,
        num_examples=INFLUENCE_PICTURES,
    )
    influence_plots.plot_influence_histograms(
        metrics["influence"],
        os.path.join(output_dir, "influence_histograms.png"),
    )
    for rank, (sample, values) in enumerate(examples):
      influence_plots.plot_sample_influence(
          sample,
          values,
          os.path.join(output_dir, "influence_samples", f"sample_{rank}.png"),
          very_influential=params.very_influential,
          extent_m=raster_extent_m(
              rasterize.RasterParams.from_config(config.raster)
          ),
          title=f"scene {int(sample.scene_index)} frame "
          f"{int(sample.frame_index)}: max influence {values.max():.3f}",
      )
  report.write_json(metrics, os.path.join(output_dir, "metrics.json"))
  report.write_metrics_csv(metrics, os.path.join(output_dir, "metrics.csv"))
  return metrics


def evaluate_checkpoint(
    workdir: str,
    step: Optional[int] = None,
    data_path: Optional[str] = None,
    output_dir: Optional[str] = None,
    overrides: Optional[dict] = None,
) -> dict:
  """Evaluates checkpoint `step` (default latest) of a training workdir.

  Args:
    workdir: the training run's folder (config.json, checkpoints/).
    step: checkpoint step; None = the latest.
    data_path: an L5-layout validation dataset; None = the run's own
      validation set (`config.data`).
    output_dir: where outputs go; default `{workdir}/eval/step_{step}`.
    overrides: {"section.field": value} changes to the saved config (e.g.
      {"eval.influence": True}); the model fields must stay as trained.

  Returns:
    The metrics dict (also written to output_dir/metrics.json), headed by
    "step", "workdir", "output_dir" and "data_path".
  """
  config = evaluation_config(load_run_config(workdir), data_path, overrides)
  model, variables, raster_params, step = restore_model(config, workdir, step)
  policy = policies.make_model_policy(
      model.apply, variables, raster_params, policies.headings_for(config)
  )
  output_dir = os.path.abspath(
      output_dir
      or os.path.join(os.path.abspath(workdir), EVAL_FOLDER, f"step_{step}")
  )
  header = {
      "step": step,
      "workdir": os.path.abspath(workdir),
      "output_dir": output_dir,
      "data_path": provision.dataset_path(config, "val"),
  }
  return evaluate_policy(policy, config, output_dir, header)


def headline(metrics: dict) -> str:
  """A few lines with the main numbers of an `evaluate_checkpoint` result."""
  lines = [f"step {metrics.get('step')}: {metrics.get('output_dir')}"]
  if "open_loop" in metrics:
    o = metrics["open_loop"]
    lines.append(
        f"  open loop:   ADE {o['ade']:.4f} m, FDE {o['fde']:.4f} m over "
        f"{o['num_samples']} samples"
    )
  if "closed_loop" in metrics:
    c = metrics["closed_loop"]
    agents = c.get("agents", "log_replay").replace("_", " ")
    lines.append(
        f"  closed loop ({agents}): collision rate {c['collision_rate']:.5f} per "
        f"scene step, {c['collision_rate_per_simulated_step']:.5f} per simulated "
        f"step ({c['collisions']} in {c['scene_steps']} scene steps, "
        f"{c['simulated_steps']} simulated: front {c['collisions_front']}, side "
        f"{c['collisions_side']}, rear {c['collisions_rear']}, "
        f"{c['passive_rear_collisions']} of them rear with a slower ego), off "
        f"reference {c['off_reference']}, {c['num_scenes']} scenes, "
        f"{c['distance_m'] / 1000:.2f} km"
    )
    if "completion" in c:
      lines.append(
          f"  completion:  {c['reached']} of {c['num_scenes']} scenes reach "
          f"their end (passive rear stops counted), "
          f"{c['driving_after_5s']} still driving after 5 s; progress "
          f"{c['progress']:.2f} of the expert's distance"
      )
    if "reactive_collision_rate" in c:
      lines.append(
          f"  closed loop (reactive agents): collision rate "
          f"{c['reactive_collision_rate']:.5f} per scene step, "
          f"{c['reactive_collision_rate_per_simulated_step']:.5f} per simulated "
          f"step ({c['reactive_collisions']} collisions: front "
          f"{c['reactive_collisions_front']}, side {c['reactive_collisions_side']},"
          f" rear {c['reactive_collisions_rear']})"
      )
  if "influence" in metrics:
    i = metrics["influence"]
    lines.append(
        f"  influence:   {i['very_influential']} very / "
        f"{i['slightly_influential']} slightly influential of "
        f"{i['num_agents']} agents"
    )
  return "\n".join(lines)
