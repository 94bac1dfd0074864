"""What a sweep's runs cost: counted work, measured rates, estimated seconds.

A dry run says how long each job will take without timing anything: the work
of its runs is counted from their configs (`count_work`), then priced with
rates measured on real runs and kept here (`MEASURED_RATES`). The counts:

  train:     epochs x train_hours x 36000 / frame_stride / batch steps per
             base model (once per training key), capped by train.max_steps;
  fine-tune: finetune.epochs x train_fraction x the same, per fine-tuned
             model (the same cap);
  evaluate:  every validation frame open loop and every validation frame of
             each closed-loop mode (one planner call per simulated step, as
             if no scene ended early), plus influence_samples x
             (max_agents + 1) calls, counted as forward passes, per distinct
             (model, evaluation settings); a fine-tuned run evaluates its base
             model too.

Closed-loop scenes end early (a collision, leaving the reference), so the
forward count is an upper bound; the evaluation rate below is measured against
this same count, so the estimate matches what such runs took.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Iterable, Optional

from avplan_jax.sweeps import plan

FRAMES_PER_HOUR = 36000


@dataclasses.dataclass
class Work:
  """Counted work of some runs (`count_work`)."""

  runs: int = 0
  train_steps: float = 0.0
  finetune_steps: float = 0.0
  forwards: float = 0.0


def _capped(steps: float, max_steps: int) -> float:
  """`steps` capped by max_steps > 0 (`train.phases.total_steps`' rule)."""
  return min(steps, float(max_steps)) if max_steps > 0 else steps


@dataclasses.dataclass(frozen=True)
class WorkItem:
  """One piece of a run's work, with the key that lets runs share it.

  kind: "trained" (a base model's steps), "finetuned" (a fine-tuned model's
  steps) or "evaluated" (forwards of one evaluation of one model); amount:
  steps or forwards. Two runs' items of one kind and key are one piece of
  work (the same model trained, the same evaluation made).
  """

  kind: str
  key: object
  amount: float


def work_items(config) -> list[WorkItem]:
  """The pieces of work of one run of `config` (see the module docstring):
  its base model's training, its fine-tuning if enabled, and one evaluation
  per model it reports (a fine-tuned run reports its base model too)."""
  c = config
  samples = c.data.train_hours * FRAMES_PER_HOUR / c.data.frame_stride
  key = plan.training_key(c)
  items = [
      WorkItem(
          "trained",
          key,
          _capped(
              c.train.epochs * samples / c.train.batch_size, c.train.max_steps
          ),
      )
  ]
  models = [key]
  if c.finetune.enabled:
    models.append(plan.finetune_key(c))
    items.append(
        WorkItem(
            "finetuned",
            plan.finetune_key(c),
            _capped(
                c.finetune.epochs
                * c.finetune.train_fraction
                * samples
                / c.train.batch_size,
                c.train.max_steps,
            ),
        )
    )
  modes = 2 if c.eval.closed_loop_agents == "both" else 1
  forwards = c.data.val_hours * FRAMES_PER_HOUR * (1 + modes)
  if c.eval.influence:
    forwards += c.eval.influence_samples * (c.data.max_agents + 1)
  settings = str(sorted(c.eval.to_dict().items()))
  items += [WorkItem("evaluated", (m, settings), forwards) for m in models]
  return items


_WORK_FIELDS = {
    "trained": "train_steps",
    "finetuned": "finetune_steps",
    "evaluated": "forwards",
}


def count_work(runs: Iterable[plan.Run], shared: Optional[dict] = None) -> Work:
  """The work of `runs`, each model trained and each evaluation made once.

  Args:
    runs: runs that share one models folder (one sweep workdir, or one job).
    shared: sets of what is already counted ({"trained", "finetuned",
      "evaluated"}), to count several groups of one workdir without counting
      a shared model twice; None starts afresh.
  """
  seen = shared if shared is not None else {}
  work = Work()
  for run in runs:
    work.runs += 1
    for item in work_items(run.config):
      counted = seen.setdefault(item.kind, set())
      if item.key not in counted:
        counted.add(item.key)
        field = _WORK_FIELDS[item.kind]
        setattr(work, field, getattr(work, field) + item.amount)
  return work


@dataclasses.dataclass(frozen=True)
class MeasuredRate:
  """Seconds per train step and per counted evaluation forward of one model
  shape on one machine class, and where they were measured."""

  model: str
  width: int
  batch_size: int
  raster_size: tuple[int, int]
  train_step_s: float
  eval_forward_s: float
  machine: str
  source: str


# Rates from the first edition of the study (results/, 2026-12-17/18; the
# study and quickstart presets share this model shape). train_step_s: the
# median of train_seconds / train_steps over its 135 base-model rows
# (p10-p90 0.25-0.50 s; data provisioning included, so the first run of a
# dataset counts its generation). eval_forward_s: the geometric parts' wall
# time less their training, 68-85 s per run, over the 27,000 forwards
# `count_work` counts for such a run (0.25 h of validation, both closed-loop
# modes).
MEASURED_RATES = (
    MeasuredRate(
        model="resnet_tiny",
        width=16,
        batch_size=32,
        raster_size=(112, 112),
        train_step_s=0.32,
        eval_forward_s=0.0028,
        machine="2-core CPU",
        source="first-edition study rows (results/)",
    ),
)

# Seconds per SGD step of the same model shape on the second edition's code
# (its rasters and perturbation targets), on the 2-core machine with nothing
# else running: `experiments.train --config configs/presets/study.py` at
# 0.25 h, `train.max_steps=400`, 2 host devices (the default), trained its
# 400 steps in 47 s of the progress bar's time, checkpoints included
# (2026-12-24, main at the commit that set this). The learning curves' median,
# 0.44 s (learning_curve.json `seconds_per_step`), was a rate under load: one
# host device, nice 19, the 2 cores shared with other work.
SECOND_EDITION_TRAIN_STEP_S = 0.12

# Seconds to generate one hour of synthetic driving, a world's scenes and map:
# 245.8 s wall for 1.98 h (docs/performance.md, `bench_synthetic
# --whole_command`, a per-run world, load 15-19 on the 2 cores). The sample
# records built from a world afterwards are not in it.
GENERATION_S_PER_HOUR = 124.0

# Relative cost of a forward pass by backbone at one width and raster: XLA's
# flop count (`cost_analysis`) of each at width 16, 112 x 112 px, against
# resnet_tiny's 36 Mflop. Used only to extrapolate a rate to a model shape
# nobody measured; the estimate then says "extrapolated".
_BACKBONE_COST = {
    "resnet_tiny": 1.0,
    "resnet18": 2.0,
    "resnet34": 3.4,
    "resnet50": 4.2,
}


@dataclasses.dataclass(frozen=True)
class Estimate:
  """Estimated seconds of some work, and how the rates were found."""

  seconds: float
  measured: bool  # False: extrapolated from another model shape
  basis: str


def _rate_for(config) -> tuple[MeasuredRate, float, bool]:
  """The rate of `config`'s model shape, and the factor that scales a
  measured rate of another shape to it (1.0 and True when measured)."""
  shape = (
      config.model.name,
      int(config.model.width),
      int(config.train.batch_size),
      tuple(int(s) for s in config.raster.size),
  )
  for rate in MEASURED_RATES:
    if (rate.model, rate.width, rate.batch_size, rate.raster_size) == shape:
      return rate, 1.0, True
  reference = MEASURED_RATES[0]
  pixels = math.prod(shape[3]) / math.prod(reference.raster_size)
  width = (shape[1] / reference.width) ** 2
  backbone = _BACKBONE_COST.get(shape[0], _BACKBONE_COST["resnet50"])
  per_sample = pixels * width * backbone / _BACKBONE_COST[reference.model]
  return reference, per_sample, False


def estimate(
    work: Work, config, train_step_s: Optional[float] = None
) -> Estimate:
  """Seconds `work` takes with `config`'s model shape (a run's config).

  `train_step_s`: seconds per train step of the measured shape, in place of
  `MEASURED_RATES`' (e.g. `SECOND_EDITION_TRAIN_STEP_S`, measured on later
  code); the basis then says so. None: the table's rate.
  """
  rate, scale, measured = _rate_for(config)
  batch = scale * config.train.batch_size / rate.batch_size
  step_s = rate.train_step_s if train_step_s is None else float(train_step_s)
  seconds = (work.train_steps + work.finetune_steps) * step_s * batch
  seconds += work.forwards * rate.eval_forward_s * scale
  basis = (
      f"measured on {rate.machine}"
      if measured
      else f"extrapolated from {rate.model} width {rate.width} on "
      f"{rate.machine}"
  )
  if train_step_s is not None:
    basis += f", {step_s:g} s per train step given"
  return Estimate(seconds=seconds, measured=measured, basis=basis)


def world_items(config) -> list[WorkItem]:
  """The synthetic worlds one run of `config` needs generated ("generated"
  items, amount in hours of driving), keyed by what picks the world
  (`workflows/provision.world_seed`): per-run training worlds by run seed,
  the shared ones and the validation world by `data.synthetic_seed` alone.
  An L5 dataset (data.source "l5") needs none."""
  data = config.data
  if data.source != "synthetic":
    return []
  train_world = (
      ("per_run", int(data.synthetic_seed), int(config.seed))
      if data.world_seeds == "per_run"
      else ("shared", int(data.synthetic_seed))
  )
  val_world = (data.world_seeds, int(data.synthetic_seed))
  return [
      WorkItem(
          "generated",
          ("train", train_world, data.train_hours),
          data.train_hours,
      ),
      WorkItem("generated", ("val", val_world, data.val_hours), data.val_hours),
  ]


def generation_seconds(hours: float) -> float:
  """Seconds to generate `hours` of synthetic driving (`GENERATION_S_PER_HOUR`)."""
  return hours * GENERATION_S_PER_HOUR


def describe_seconds(seconds: float) -> str:
  """'42 s', '7 min', '2.5 h'."""
  if seconds < 90:
    return f"{seconds:.0f} s"
  if seconds < 5400:
    return f"{seconds / 60:.0f} min"
  return f"{seconds / 3600:.1f} h"
