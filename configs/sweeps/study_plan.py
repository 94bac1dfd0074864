r"""The study as an ordered list of parts (`avplan_jax.sweeps.parts.Part`).

  python -m experiments.study --preset study --workdir /tmp/study --hours 2

Order: what the paper's findings need first, so a study cut short by time still
tests the most. The quality grid goes first, each cell with its fine-tuned twin
in the same part (the fine-tune grid reuses the grid's trained models, which
live only in the scratch workdir), the full-range row and the 360-deg column
first (the range and FoV checks compare along them); then agent influence,
geometric accuracy, and quantity vs quality (the most expensive: its 10x cells
train on ten times the data).
"""

from avplan_jax.sweeps import parts as study
from configs.sweeps import (
    finetune_grid,
    geometric,
    influence,
    quality_grid,
    quantity_quality,
    range_fov_name,
)


def grid_order():
  """(range_m, fov_deg) of the quality grid, the ones its checks lean on first."""
  full = float("inf")
  first = [
      (full, 360.0),
      (full, 70.0),
      (20.0, 360.0),
      (40.0, 360.0),
      (full, 130.0),
      (full, 270.0),
      (60.0, 360.0),
  ]
  rest = [
      (r, f)
      for r in quality_grid.RANGES_M
      for f in quality_grid.FOVS_DEG
      if (r, f) not in first
  ]
  return first + rest


def parts(preset="study"):
  """The study's parts in running order."""
  grid = quality_grid.get_config(preset)
  tuned = finetune_grid.get_config(preset)
  result = []
  for range_m, fov_deg in grid_order():
    name = range_fov_name(range_m, fov_deg)
    result.append(
        study.Part(
            "quality_grid",
            (study.Step(grid, (name,)), study.Step(tuned, (name + "_ft",))),
        )
    )
  result += study.parts_of("influence", influence.get_config(preset))
  result += study.parts_of("geometric", geometric.get_config(preset))
  quantity = quantity_quality.get_config(preset)
  names = [c["name"] for c in quantity.sweep.cells]
  # A fine-tuned 10x cell with its base cell: they share the trained model.
  groups = [
      [n] + ([n + "_ft"] if n + "_ft" in names else [])
      for n in names
      if not n.endswith("_ft")
  ]
  result += study.parts_of("quantity_quality", quantity, groups)
  return result
