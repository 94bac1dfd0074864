"""Paired contrasts between the quickstart cells (intervals.contrast_interval)."""
import sys
from avplan_jax.sweeps import intervals, results
rows = results.read_rows(sys.argv[1])
by = {}
for r in rows:
  by.setdefault(r["cell"], []).append(r)
T = intervals.Term
def show(name, terms, metric):
  i = intervals.contrast_interval(terms, metric)
  print(f"{name:48s} {metric:16s} {i.estimate:+.4f} [{i.low:+.4f}, {i.high:+.4f}] seeds={i.seeds} scenes={i.scenes}")
for metric in ("ade", "collision_rate"):
  show("FoV: mean(70) - mean(360) over ranges", [T(.5, tuple(by["range_20m_fov_70"])), T(.5, tuple(by["range_full_fov_70"])), T(-.5, tuple(by["range_20m_fov_360"])), T(-.5, tuple(by["range_full_fov_360"]))], metric)
  show("Range: mean(20 m) - mean(full) over FoVs", [T(.5, tuple(by["range_20m_fov_70"])), T(.5, tuple(by["range_20m_fov_360"])), T(-.5, tuple(by["range_full_fov_70"])), T(-.5, tuple(by["range_full_fov_360"]))], metric)
  show("20 m/360 - full/360", [T(1, tuple(by["range_20m_fov_360"])), T(-1, tuple(by["range_full_fov_360"]))], metric)
  show("full/70 - full/360", [T(1, tuple(by["range_full_fov_70"])), T(-1, tuple(by["range_full_fov_360"]))], metric)
