"""Paired contrasts between grid cells (intervals.contrast_interval).

  python results/quality_grid/contrasts.py results/quality_grid > results/quality_grid/contrasts.txt

Two sections: every cell against AV-grade, then each range against its
neighbours at every FoV. The second was added after the range verdict was
seen, to find which cells carry it; it is exploratory and changes no verdict.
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


def show(label: str, terms: list, metric: str) -> None:
  i = intervals.contrast_interval(terms, metric)
  print(f"{label:46s} {metric:24s} {i.estimate:+.4f} "
        f"[{i.low:+.4f}, {i.high:+.4f}] seeds={i.seeds} scenes={i.scenes}")


def grid_cell(range_name: str, fov: int) -> tuple:
  return tuple(by_cell[f"range_{range_name}_fov_{fov}"])


print("# Every cell against AV-grade")
for metric in ("ade", "collision_rate", "reactive_collision_rate"):
  for cell in sorted(by_cell):
    if cell == reference or len(by_cell[cell]) < 2:
      continue
    terms = [T(1.0, tuple(by_cell[cell])), T(-1.0, tuple(by_cell[reference]))]
    show(f"{cell:24s} - {reference}", terms, metric)

print()
print("# Range neighbours at each FoV, ADE (exploratory, after the verdict)")
fovs = (70, 130, 270, 360)
for fov in fovs:
  for first, second in (("40m", "20m"), ("40m", "60m"), ("60m", "20m")):
    terms = [T(1.0, grid_cell(first, fov)), T(-1.0, grid_cell(second, fov))]
    show(f"range_{first}_fov_{fov} - range_{second}_fov_{fov}", terms, "ade")
# Range check (a), M(20 m) - M(40 m), without the 70° column.
wide = (130, 270, 360)
terms = [T(1.0 / len(wide), grid_cell("20m", f)) for f in wide] + [
    T(-1.0 / len(wide), grid_cell("40m", f)) for f in wide
]
show("range (a) gain 20->40 m over 130/270/360 only", terms, "ade")
