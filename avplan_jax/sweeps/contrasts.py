"""Paired contrasts between the cells of a published sweep, as text lines.

Each set here is the table in one `results/<sweep>/contrasts.txt`: a fixed list
of contrasts (`intervals.contrast_interval`: estimate and 95 % interval over
validation scenes and seeds), one line each. `experiments.contrasts` prints a
set for a sweep's folder of rows.

* `quality_grid`: every cell against AV-grade, then each range against its
  neighbours at every FoV. The second section was added after the range
  verdict was seen, to find which cells carry it; it is exploratory and changes
  no verdict.
* `quickstart`: the FoV and range main effects of the 2 x 2 quickstart grid,
  and each degraded cell against full range / 360°.

`DETECTABLE_TABLES`: the contrasts `experiments.sweep` prints after a sweep's
summary, each with its minimum detectable effect beside its interval (the
quickstart's, so a newcomer reads what such a small run can and cannot show).
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

from avplan_jax.sweeps import intervals
from avplan_jax.sweeps import power

# The quality grid's reference cell (AV-grade: full range, 360° FoV).
QUALITY_GRID_REFERENCE = "range_full_fov_360"


def by_cell(rows: Sequence[dict]) -> dict[str, list[dict]]:
  """{cell name: its rows}, in the rows' order."""
  cells = {}
  for row in rows:
    cells.setdefault(row["cell"], []).append(row)
  return cells


def contrast_line(
    label: str, terms: list, metric: str, label_width: int, metric_width: int
) -> str:
  """One contrast: label, metric, estimate [low, high], seeds and scenes."""
  i = intervals.contrast_interval(terms, metric)
  return (
      f"{label:{label_width}s} {metric:{metric_width}s} {i.estimate:+.4f} "
      f"[{i.low:+.4f}, {i.high:+.4f}] seeds={i.seeds} scenes={i.scenes}"
  )


def quality_grid(rows: Sequence[dict]) -> list[str]:
  """The quality grid's contrasts (`results/quality_grid/contrasts.txt`)."""
  cells = by_cell(rows)
  reference = QUALITY_GRID_REFERENCE
  term = intervals.Term

  def show(label: str, terms: list, metric: str) -> str:
    return contrast_line(label, terms, metric, 46, 24)

  def grid_cell(range_name: str, fov: int) -> tuple:
    return tuple(cells[f"range_{range_name}_fov_{fov}"])

  lines = ["# Every cell against AV-grade"]
  for metric in ("ade", "collision_rate", "reactive_collision_rate"):
    for cell in sorted(cells):
      if cell == reference or len(cells[cell]) < 2:
        continue
      terms = [
          term(1.0, tuple(cells[cell])),
          term(-1.0, tuple(cells[reference])),
      ]
      lines.append(show(f"{cell:24s} - {reference}", terms, metric))

  lines += [
      "",
      "# Range neighbours at each FoV, ADE (exploratory, after the verdict)",
  ]
  for fov in (70, 130, 270, 360):
    for first, second in (("40m", "20m"), ("40m", "60m"), ("60m", "20m")):
      terms = [
          term(1.0, grid_cell(first, fov)),
          term(-1.0, grid_cell(second, fov)),
      ]
      lines.append(
          show(
              f"range_{first}_fov_{fov} - range_{second}_fov_{fov}",
              terms,
              "ade",
          )
      )
  # Range check (a), M(20 m) - M(40 m), without the 70° column.
  wide = (130, 270, 360)
  terms = [term(1.0 / len(wide), grid_cell("20m", f)) for f in wide] + [
      term(-1.0 / len(wide), grid_cell("40m", f)) for f in wide
  ]
  lines.append(
      show("range (a) gain 20->40 m over 130/270/360 only", terms, "ade")
  )
  return lines


QUICKSTART_CELLS = (
    "range_20m_fov_70",
    "range_full_fov_70",
    "range_20m_fov_360",
    "range_full_fov_360",
)


def quickstart_contrasts(rows: Sequence[dict]) -> list[tuple[str, list]]:
  """(label, terms) of the quickstart's contrasts, the same for each metric.

  Raises:
    KeyError: a cell of `QUICKSTART_CELLS` has no rows.
  """
  cells = by_cell(rows)
  term = intervals.Term

  def cell(name: str) -> tuple:
    return tuple(cells[name])

  return [
      (
          "FoV: mean(70) - mean(360) over ranges",
          [
              term(0.5, cell("range_20m_fov_70")),
              term(0.5, cell("range_full_fov_70")),
              term(-0.5, cell("range_20m_fov_360")),
              term(-0.5, cell("range_full_fov_360")),
          ],
      ),
      (
          "Range: mean(20 m) - mean(full) over FoVs",
          [
              term(0.5, cell("range_20m_fov_70")),
              term(0.5, cell("range_20m_fov_360")),
              term(-0.5, cell("range_full_fov_70")),
              term(-0.5, cell("range_full_fov_360")),
          ],
      ),
      (
          "20 m/360 - full/360",
          [
              term(1, cell("range_20m_fov_360")),
              term(-1, cell("range_full_fov_360")),
          ],
      ),
      (
          "full/70 - full/360",
          [
              term(1, cell("range_full_fov_70")),
              term(-1, cell("range_full_fov_360")),
          ],
      ),
  ]


QUICKSTART_METRICS = ("ade", "collision_rate")


def quickstart(rows: Sequence[dict]) -> list[str]:
  """The quickstart sweep's contrasts (`results/quickstart/contrasts.txt`)."""
  lines = []
  for metric in QUICKSTART_METRICS:
    for label, terms in quickstart_contrasts(rows):
      lines.append(contrast_line(label, terms, metric, 48, 16))
  return lines


DETECTABLE_WIDTH = 100  # characters per line of `detectable_table`


def _signed(value: float) -> str:
  return f"{value:+.4f}" if math.isfinite(value) else "n/a"


def detectable_row(label: str, metric: str, interval) -> str:
  """One contrast: label, metric, estimate, 95 % interval and the minimum
  detectable effect (`power.mde_from_half_width`; "n/a" without a bounded
  interval over >= 2 seeds)."""
  if interval.bounded:
    bounds = f"[{_signed(interval.low)}, {_signed(interval.high)}]"
    mde = power.mde_from_half_width(interval.half_width, interval.seeds)
  else:
    bounds, mde = "(no interval)", math.nan
  detectable = f"{mde:.4f}" if math.isfinite(mde) else "n/a"
  return (
      f"  {label:40s} {metric:14s} {_signed(interval.estimate):>8s}  "
      f"{bounds:20s} {detectable:>10s}"
  ).rstrip()


def quickstart_detectable(rows: Sequence[dict]) -> list[str]:
  """The quickstart's contrasts as the sweep prints them: estimate, 95 %
  interval and, beside it, the smallest effect a run of this size detects
  with `power.POWER` power, so an interval holding 0 reads "no effect larger
  than X". Fits `DETECTABLE_WIDTH` columns; one line saying which cells are
  missing when not every cell has rows."""
  missing = [c for c in QUICKSTART_CELLS if c not in by_cell(rows)]
  if missing:
    return [f"(contrasts need rows of every cell; none yet of {missing})"]
  found = [
      (label, metric, intervals.contrast_interval(terms, metric))
      for metric in QUICKSTART_METRICS
      for label, terms in quickstart_contrasts(rows)
  ]
  # Over the contrasts that have a value (a metric the rows lack has none).
  seeds = sorted({i.seeds for _, _, i in found if i.seeds}) or [0]
  scenes = sorted({i.scenes for _, _, i in found if i.seeds}) or [0]
  lines = [
      "Contrasts: 95 % intervals over validation scenes (paired) and seeds",
      f"  {'contrast':40s} {'metric':14s} {'estimate':>8s}  "
      f"{'95 % interval':20s} {'detectable':>10s}",
  ]
  lines.append("  " + "-" * (len(lines[1]) - 2))
  lines += [detectable_row(label, m, i) for label, m, i in found]
  lines += [
      f"  seeds per cell: {', '.join(map(str, seeds))}; scenes resampled: "
      f"{', '.join(map(str, scenes))}. detectable: the smallest true effect",
      f"  this run finds with {100 * power.POWER:g} % power (two-sided, 95 %;"
      " sweeps/power.py); an interval",
      '  holding 0 reads "no effect larger than the detectable one".',
  ]
  return lines


# Per sweep name, the contrast table `experiments.sweep` prints after the
# summary.
DETECTABLE_TABLES: dict[str, Callable[[Sequence[dict]], list[str]]] = {
    "quickstart": quickstart_detectable,
}


# The sets by name (`experiments.contrasts --sweep`).
SETS: dict[str, Callable[[Sequence[dict]], list[str]]] = {
    "quality_grid": quality_grid,
    "quickstart": quickstart,
}
