"""Paired contrasts of each grid cell against AV-grade (intervals.contrast_interval).

  python results/quality_grid/contrasts.py results/quality_grid > results/quality_grid/contrasts.txt
"""

import sys

from avplan_jax.sweeps import intervals
from avplan_jax.sweeps import results

rows = results.read_rows(sys.argv[1])
by_cell = {}
for row in rows:
  by_cell.setdefault(row["cell"], []).append(row)
reference = "range_full_fov_360"
T = intervals.Term
for metric in ("ade", "collision_rate", "reactive_collision_rate"):
  for cell in sorted(by_cell):
    if cell == reference or len(by_cell[cell]) < 2:
      continue
    terms = [T(1.0, tuple(by_cell[cell])), T(-1.0, tuple(by_cell[reference]))]
    i = intervals.contrast_interval(terms, metric)
    print(f"{cell:24s} - {reference:20s} {metric:24s} {i.estimate:+.4f} "
          f"[{i.low:+.4f}, {i.high:+.4f}] seeds={i.seeds} scenes={i.scenes}")
