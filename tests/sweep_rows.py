"""Hand-made sweep result rows (the runner's on-disk format), shared by the tests."""

import math

from avplan_jax.config_overrides import apply_overrides
from avplan_jax.evaluation import report
from avplan_jax.sweeps import results
from configs import base

# Every metric key a result row carries; closed-loop ones default to NaN-free 0.
METRIC_KEYS = (
    "ade",
    "fde",
    "num_samples",
    "collision_rate",
    "collisions",
    "collisions_front",
    "collisions_side",
    "collisions_rear",
    "off_reference",
    "off_reference_rate",
    "collisions_per_1000km",
    "scene_steps",
    "simulated_steps",
    "distance_m",
    "num_scenes",
    "completed",
    "train_hours",
    "finetune_hours",
    "train_steps",
    "train_seconds",
)


def metrics(ade, collision_rate=0.01, **extra):
  """A full metrics dict: the given ADE / collision rate, FDE = 2 ADE, fixed scale
  (1000 steps, so collisions = 1000 x collision rate, 2 off-reference events).
  """
  values = {k: 0 for k in METRIC_KEYS}
  values.update(
      ade=ade,
      fde=2.0 * ade,
      collision_rate=collision_rate,
      num_samples=400,
      scene_steps=1000,
      simulated_steps=800,
      num_scenes=10,
      distance_m=5000.0,
      off_reference=2,
      off_reference_rate=0.002,
      train_hours=1.0,
      train_steps=120,
      train_seconds=30.0,
  )
  if math.isfinite(collision_rate):
    values["collisions"] = int(round(1000 * collision_rate))
  values.update(extra)
  return values


def open_loop_scenes(ade, offsets, samples=10):
  """Per-scene open-loop sums: scene s has per-sample ADE `ade + offsets[s]`."""
  return {
      "scene_index": list(range(len(offsets))),
      "ade_sum": [(ade + o) * samples for o in offsets],
      "fde_sum": [2.0 * (ade + o) * samples for o in offsets],
      "num_samples": [samples] * len(offsets),
  }


def row(
    cell,
    seed,
    ade,
    collision_rate=0.01,
    *,
    range_m=math.inf,
    fov_deg=360.0,
    iou=1.0,
    rotation_deg=0.0,
    hours=1.0,
    finetune=False,
    before=None,
    influence=None,
    step_error=None,
    sweep="test",
    scene_offsets=None,
    **extra_metrics,
):
  """One result row with a real resolved config.

  Args:
    before: (ade, collision_rate) of the model before fine-tuning, or None.
    step_error: the per-step error curve (default: 12 steps rising to 2 ADE).
    scene_offsets: per-scene ADE offsets (`open_loop_scenes`) for the row's
      `per_scene` sums (and its before-fine-tuning ones); None = no per-scene
      data, as in rows written before it existed.
  """
  config = apply_overrides(
      base.get_config(),
      {
          "seed": seed,
          "degrade.seed": seed,
          "data.train_hours": float(hours),
          "degrade.range_m": float(range_m),
          "degrade.fov_deg": float(fov_deg),
          "degrade.iou": float(iou),
          "degrade.rotation_noise_deg": float(rotation_deg),
          "finetune.enabled": finetune,
      },
  )
  if step_error is None:
    step_error = [ade * (t + 1) / 6.0 for t in range(12)]
  return {
      "cell": cell,
      "seed": seed,
      "run": f"{cell}__seed{seed}",
      "sweep": sweep,
      "edition": results.EDITION,
      "config": config.to_dict(),
      "metrics": metrics(ade, collision_rate, **extra_metrics),
      "metrics_before_finetune": (
          metrics(*before) if before is not None else None
      ),
      "per_scene": (
          None
          if scene_offsets is None
          else {"open_loop": open_loop_scenes(ade, scene_offsets)}
      ),
      "per_scene_before_finetune": (
          None
          if scene_offsets is None or before is None
          else {"open_loop": open_loop_scenes(before[0], scene_offsets)}
      ),
      "curves": {"step_error": step_error},
      "influence": influence,
  }


def histogram(edges, agents, very, slightly):
  """An influence histogram dict as `influence.influence_metrics` writes it."""

  def fraction(counts):
    return [c / a if a else math.nan for c, a in zip(counts, agents)]

  return {
      "edges": list(edges),
      "agents": list(agents),
      "very": list(very),
      "slightly": list(slightly),
      "very_fraction": fraction(very),
      "slightly_fraction": fraction(slightly),
  }


def influence(distance, bearing, sector):
  """An influence dict from (agents, very, slightly) count triples per histogram.

  Distance bins: 0-10, ..., 90-100, >= 100 m (11); bearing bins: 30 deg from -180
  (12); sectors front / side / back.
  """
  by_distance = histogram([10.0 * i for i in range(11)], *distance)
  return {
      "num_agents": int(sum(distance[0])),
      "very_influential": int(sum(distance[1])),
      "slightly_influential": int(sum(distance[2])),
      "mean_influence": 0.05,
      "by_distance": by_distance,
      "by_bearing": histogram([-180.0 + 30.0 * i for i in range(12)], *bearing),
      "by_sector": histogram(["front", "side", "back"], *sector),
  }


def write_rows(workdir, rows):
  """Writes rows where the sweep runner does (results/<run>.json)."""
  for r in rows:
    report.write_json(r, results.result_path(str(workdir), r["run"]))


RANGES = (20.0, 40.0, 60.0, math.inf)
FOVS = (70.0, 130.0, 270.0, 360.0)


def grid_rows(
    ade, collision_rate=lambda r, f: 0.01, seed_offsets=(0.0,), **kwargs
):
  """The 4 x 4 range x FoV grid: ade(range, fov) + offset per seed.

  Cell names are short and unlike the sweep's (r20_f70, rfull_f360), so a test
  shows that cells are found by config.
  """
  rows = []
  for range_m in RANGES:
    for fov_deg in FOVS:
      name = (
          f"r{'full' if range_m == math.inf else f'{range_m:g}'}_f{fov_deg:g}"
      )
      if kwargs.get("finetune"):
        name += "_ft"
      for seed, offset in enumerate(seed_offsets):
        rows.append(
            row(
                name,
                seed,
                ade(range_m, fov_deg) + offset,
                collision_rate(range_m, fov_deg),
                range_m=range_m,
                fov_deg=fov_deg,
                **kwargs,
            )
        )
  return rows
