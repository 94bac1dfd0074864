"""The GPU benchmark suite runs end to end at tiny sizes (so it never rots)."""

import math

from benchmarks import gpu_suite


def test_tiny_suite_prints_every_figure():
  lines = []
  figures = gpu_suite.run_suite(gpu_suite.TINY, log=lines.append)
  assert [r["preset"] for r in figures["train"]] == ["cpu"]
  for row in figures["train"]:
    assert row["full"] > 0 and row["model_only"] > 0
    assert math.isfinite(row["pipeline_share"])
  assert all(r["rasters_per_s"] > 0 for r in figures["raster"])
  loop = figures["loop"]
  assert loop["steps_per_s"] > 0 and loop["planner_per_s"] > 0
  assert loop["influence_per_s"] > 0
  assert isinstance(figures["peak_memory"], str)
  text = "\n".join(lines)
  for part in (
      "train   cpu",
      "raster   cpu",
      "closed loop",
      "influence",
      "peak device memory",
  ):
    assert part in text
