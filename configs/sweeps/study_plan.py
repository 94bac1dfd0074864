r"""The study as an ordered list of parts (`avplan_jax.sweeps.parts.Part`).

  python -m experiments.study --preset study --workdir /tmp/study --hours 2

Order: what the paper's findings need first, so a study cut short by time still
tests the most. Each grid cell runs with its fine-tuned twin in the same part
(the fine-tune grid reuses the grid's trained models, which live only in the
scratch workdir). First the grid's full-range row and 360-deg column (the range,
FoV and fine-tuning checks compare along them); then one first test of each
other finding (`PROBE_CELLS`): agent influence, the noisiest geometric cell and
quantity vs quality (the most expensive: its 10x cells train on ten times the
data); then the rest of the grid and of each sweep.

`PLANS` names the plans `experiments.study --plan` runs: the study, the
sensor-mix sweep that builds on it (`sensor_mix_parts`, issue 19), run the
same way into results/sensor_mix/, and the study's second edition
(`second_edition.py`, issue 31), published under `PLAN_RESULTS`' folder.
"""

from avplan_jax.sweeps import parts as study
from configs.sweeps import (
    finetune_grid,
    geometric,
    influence,
    quality_grid,
    quantity_quality,
    range_fov_name,
    second_edition,
    sensor_mix,
)


def grid_first():
  """(range_m, fov_deg) of the grid cells the range, FoV and fine-tuning checks
  lean on: the full-range row and the 360-deg column."""
  full = float("inf")
  return [
      (full, 360.0),
      (full, 70.0),
      (20.0, 360.0),
      (40.0, 360.0),
      (full, 130.0),
      (full, 270.0),
      (60.0, 360.0),
  ]


def grid_order():
  """(range_m, fov_deg) of the quality grid, `grid_first` first."""
  first = grid_first()
  rest = [
      (r, f)
      for r in quality_grid.RANGES_M
      for f in quality_grid.FOVS_DEG
      if (r, f) not in first
  ]
  return first + rest


# The cells that give each finding after the grid's first cells its first test
# (findings.py): geometric compares the noisiest cell with AV-grade; quantity
# needs 1x and 10x AV-grade and one 10x degraded cell with its fine-tuned twin.
# Geometric's AV-grade and 20 m cells and quantity's 1x AV-grade borrow the
# grid's rows (same config).
PROBE_CELLS = {
    "geometric": ("iou_1_rot_0", "iou_0.1_rot_30", "range_20m_fov_360"),
    "quantity_quality": (
        "av_grade_1x",
        "av_grade_10x",
        "range_20m_fov_360_10x",
    ),
}


def _split(sweep_parts, cells):
  """(parts holding any of `cells`, the others), each in their order."""

  def probe(part):
    return any(c in cells for step in part.steps for c in step.cells)

  return (
      [p for p in sweep_parts if probe(p)],
      [p for p in sweep_parts if not probe(p)],
  )


def parts(preset="study"):
  """The study's parts in running order."""
  grid = quality_grid.get_config(preset)
  tuned = finetune_grid.get_config(preset)
  grid_parts = []
  for range_m, fov_deg in grid_order():
    name = range_fov_name(range_m, fov_deg)
    grid_parts.append(
        study.Part(
            "quality_grid",
            (study.Step(grid, (name,)), study.Step(tuned, (name + "_ft",))),
        )
    )
  geometric_probe, geometric_rest = _split(
      study.parts_of("geometric", geometric.get_config(preset)),
      PROBE_CELLS["geometric"],
  )
  quantity = quantity_quality.get_config(preset)
  names = [c["name"] for c in quantity.sweep.cells]
  # A fine-tuned 10x cell with its base cell: they share the trained model.
  # The first edition ran the paper's protocol only: the equal-steps arm
  # (`*_10x_equal_steps*`) came with the second edition, whose plan runs it.
  groups = [
      [n] + ([n + "_ft"] if n + "_ft" in names else [])
      for n in names
      if not n.endswith("_ft") and quantity_quality.EQUAL_STEPS_SUFFIX not in n
  ]
  quantity_probe, quantity_rest = _split(
      study.parts_of("quantity_quality", quantity, groups),
      PROBE_CELLS["quantity_quality"],
  )
  return (
      grid_parts[: len(grid_first())]
      + study.parts_of("influence", influence.get_config(preset))
      + geometric_probe
      + quantity_probe
      + grid_parts[len(grid_first()) :]
      + geometric_rest
      + quantity_rest
  )


def sensor_mix_parts(preset="study"):
  """The sensor-mix sweep, one part per cell: the single profiles, then the
  mixes, then the cheap profiles at more hours (the dearest last)."""
  return study.parts_of("sensor_mix", sensor_mix.get_config(preset))


PLANS = {
    "study": parts,
    "sensor_mix": sensor_mix_parts,
    "second_edition": second_edition.parts,
}
# Where each plan publishes (`experiments.study --results` by default): the
# second edition beside the first, whose rows share its cell names.
PLAN_RESULTS = {
    "study": "results",
    "sensor_mix": "results",
    "second_edition": second_edition.RESULTS,
}
