"""The published contrasts.txt of each sweep is what its contrast set prints;
the quickstart's printed contrasts carry their detectable effects."""

import math
import pathlib
import statistics

import pytest

from avplan_jax.sweeps import contrasts
from avplan_jax.sweeps import results
from configs.sweeps import quickstart as quickstart_config

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("sweep", sorted(contrasts.SETS))
def test_published_contrasts_are_remade_byte_for_byte(sweep):
  folder = ROOT / "results" / sweep
  lines = contrasts.SETS[sweep](results.read_rows(str(folder)))
  published = (folder / "contrasts.txt").read_text()
  assert "".join(line + "\n" for line in lines) == published


def _rows(ade_by_cell):
  return [
      {
          "cell": name,
          "seed": seed,
          "run": f"{name}__seed{seed}",
          "metrics": {"ade": value},
      }
      for name, values in ade_by_cell.items()
      for seed, value in enumerate(values)
  ]


QUICKSTART_ADE = {  # 3 seeds per cell, no per-scene data: seed noise only
    "range_full_fov_360": (1.0, 1.2, 1.4),
    "range_20m_fov_360": (1.5, 1.6, 2.0),
    "range_full_fov_70": (1.1, 1.5, 1.6),
    "range_20m_fov_70": (1.9, 2.0, 2.4),
}


def test_quickstart_table_gives_each_contrast_its_detectable_effect():
  lines = contrasts.quickstart_detectable(_rows(QUICKSTART_ADE))
  assert max(len(line) for line in lines) <= contrasts.DETECTABLE_WIDTH
  (line,) = [l for l in lines if "20 m/360 - full/360" in l and "ade" in l]
  # Two independent cells of 3 seeds: SE = sqrt(s_a^2 / 3 + s_b^2 / 3), the
  # interval t(0.975, 2) SE either side, and the effect found with 80 %
  # power (t(0.975, 2) + t(0.8, 2)) SE.
  se = math.sqrt(
      statistics.variance(QUICKSTART_ADE["range_20m_fov_360"]) / 3
      + statistics.variance(QUICKSTART_ADE["range_full_fov_360"]) / 3
  )
  estimate = 1.7 - 1.2
  t_alpha, t_power = 4.302653, 1.060660
  assert line.split()[-4:] == [
      f"{estimate:+.4f}",
      f"[{estimate - t_alpha * se:+.4f},",
      f"{estimate + t_alpha * se:+.4f}]",
      f"{(t_alpha + t_power) * se:.4f}",
  ]
  # The rows hold no collision counts: no interval, no detectable effect.
  (rate,) = [l for l in lines if "full/70 - full/360" in l and "collision" in l]
  assert rate.split()[-4:] == ["n/a", "(no", "interval)", "n/a"]
  assert "seeds per cell: 3; scenes resampled: 0" in lines[-3]


def test_quickstart_table_waits_for_every_cell():
  rows = _rows({k: v for k, v in QUICKSTART_ADE.items() if "70" not in k})
  (line,) = contrasts.quickstart_detectable(rows)
  assert "range_20m_fov_70" in line and "range_full_fov_70" in line


def test_the_quickstart_sweep_prints_its_contrast_table():
  sweep = quickstart_config.get_config()
  table = contrasts.DETECTABLE_TABLES[sweep.sweep.name]
  assert table is contrasts.quickstart_detectable
  assert sorted(c["name"] for c in sweep.sweep.cells) == sorted(
      contrasts.QUICKSTART_CELLS
  )
