"""Data-scaling curves: rows to curves, equivalent hours, the report end to end."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from avplan_jax.sweeps import scaling_curves
from avplan_jax.sweeps.scaling import Fit
from avplan_jax.workflows import budget_report
from avplan_jax.workflows import data_scaling_report
from configs import sensor_budget as sensor_budget_config
from tests import sweep_rows

HOURS = (0.25, 0.5, 1.0, 2.0)
SEEDS = (0, 1, 2)
SCENES = 6
SCENE_OFFSETS = [-0.05, -0.02, 0.0, 0.0, 0.02, 0.05]
SEED_NOISE = (-0.004, 0.0, 0.004)
# The constructed laws: AV-grade's error at 1 h is 1 + 0.5 = 1.5 m; the
# 20 m / 70 deg setting reaches it at (2 / 0.9)^2 = 4.94 h, beyond the 2 h
# measured; dashcam (0.8 h^-0.5 + 0.6) at (0.8 / 0.9)^2 = 0.79 h, inside.
AV = Fit(1.0, 0.5, 0.5)
CUT = Fit(2.0, 0.5, 0.6)
DASHCAM = Fit(0.8, 0.5, 0.6)


def _closed_loop(off_reference_scenes):
  """Per-scene closed-loop counts: the first scenes end off the reference,
  the last one in a collision, the rest reach their end (200 steps)."""
  off = [int(s < off_reference_scenes) for s in range(SCENES)]
  collided = [0] * (SCENES - 1) + [1 - off[-1]]
  return {
      "scene_index": list(range(SCENES)),
      "collisions": collided,
      "off_reference": off,
      "simulated_steps": [60 if o or c else 200 for o, c in zip(off, collided)],
      "scene_steps": [200] * SCENES,
  }


def _row(name, law, hours, seed, **kwargs):
  fleet = kwargs.pop("fleet", None)
  ade = float(law(hours)) + SEED_NOISE[seed]
  row = sweep_rows.row(
      f"{name}_{hours:g}h",
      seed,
      ade,
      hours=hours,
      scene_offsets=SCENE_OFFSETS,
      train_steps=1200,
      train_epochs=12.5,
      **kwargs,
  )
  row["config"]["train"]["max_steps"] = 1200
  if fleet:
    row["config"]["degrade"]["fleet"]["names"] = [fleet]
    row["config"]["degrade"]["fleet"]["proportions"] = [1.0]
  # AV-grade at 0.25 h: 4 of 6 scenes end off the reference (closed loop not
  # measurable there); elsewhere 1 of 6.
  off = 4 if hours == 0.25 else 1
  row["per_scene"]["closed_loop"] = _closed_loop(off)
  return row


def _rows():
  rows = []
  for hours in HOURS:
    for seed in SEEDS:
      rows.append(_row("av_grade", AV, hours, seed))
      rows.append(
          _row("range_20m_fov_70", CUT, hours, seed, range_m=20.0, fov_deg=70.0)
      )
      rows.append(_row("dashcam", DASHCAM, hours, seed, fleet="dashcam"))
  return rows


def _curve(law, hours=HOURS, noise=0.003, seed=0):
  rng = np.random.default_rng(seed)
  hours = np.asarray(hours, np.float64)
  values = (
      law(hours)[:, None, None]
      + np.asarray(SCENE_OFFSETS)[None, None, :]
      + rng.normal(0.0, noise, (hours.size, len(SEEDS), 1))
  )
  return scaling_curves.Curve(
      perception=None,
      hours=hours,
      values=values,
      weights=np.ones(SCENES),
      seeds=np.full(hours.size, len(SEEDS)),
  )


def _equivalent(av, other, at_hours, draws, seed=0):
  fitted = scaling_curves.fit_curves(
      {"av": av, "other": other}, np.random.default_rng(seed), draws
  )
  return scaling_curves.equivalent_hours(
      other, fitted["av"], fitted["other"], at_hours
  )


def test_equivalent_hours_of_constructed_fits_are_the_algebras():
  wide = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
  at_one = _equivalent(_curve(AV, wide), _curve(CUT, wide, seed=1), 1.0, 100)
  # 2 h^-0.5 + 0.6 = 1.5  ->  h = (2 / 0.9)^2.
  assert at_one.hours == pytest.approx((2 / 0.9) ** 2, rel=0.1)
  assert at_one.low <= (2 / 0.9) ** 2 <= at_one.high
  assert not at_one.beyond_range and "beyond" not in at_one.text()
  assert at_one.multiplier == pytest.approx(at_one.hours)
  assert at_one.never_share == 0.0
  # Measured at 0.25-2 h only, the same answer lies beyond the range.
  narrow = _equivalent(_curve(AV), _curve(CUT, seed=1), 1.0, 50)
  assert narrow.hours == pytest.approx((2 / 0.9) ** 2, rel=0.2)
  assert narrow.beyond_range
  assert narrow.text().startswith("beyond the range measured (0.25-2 h")
  # Against itself a setting matches at the hours asked.
  same = _equivalent(_curve(AV), _curve(AV), 2.0, 50)
  assert same.hours == pytest.approx(2.0) and same.low <= 2.0 <= same.high


def test_a_setting_whose_floor_lies_above_the_av_error_never_matches_it():
  high_floor = Fit(0.5, 0.5, 1.6)  # floor 1.6 m > AV-grade's 1.5 m at 1 h
  result = _equivalent(_curve(AV), _curve(high_floor, seed=2), 1.0, 50)
  assert math.isinf(result.hours) and result.never_share == 1.0
  assert result.text().startswith("never")


def test_rows_become_curves_per_setting_with_unmeasurable_sizes_left_out():
  rows = _rows()
  ade = scaling_curves.curves_of(rows, "ade")
  labels = [c.label for c in ade.values()]
  assert labels[0] == "AV-grade" and len(labels) == 3
  assert "100 % dashcam" in labels and "20 m / 70°" in labels
  av = next(iter(ade.values()))
  assert av.values.shape == (4, 3, SCENES)
  np.testing.assert_allclose(
      av.values[:, 1, :], AV(np.asarray(HOURS))[:, None] + SCENE_OFFSETS
  )
  assert list(av.seeds) == [3, 3, 3, 3]
  # Closed loop: 0.25 h's AV-grade rows end off the reference in 4 of 6
  # scenes, so that size is left out of every closed-loop curve.
  assert list(scaling_curves.unmeasurable_sizes(rows)) == [0.25]
  reached = scaling_curves.curves_of(rows, "not_reached")
  for curve in reached.values():
    assert list(curve.measured()) == [False, True, True, True]
    # 1 off the reference and 1 collision of 6 scenes fail to reach the end.
    np.testing.assert_allclose(curve.size_errors()[1:], 2 / 6)
  rate = next(iter(scaling_curves.curves_of(rows, "collision_rate").values()))
  np.testing.assert_allclose(rate.size_errors()[1:], 1 / (SCENES * 200))
  # Fine-tuned rows are not on the curves.
  tuned = sweep_rows.row("ft", 0, 9.0, finetune=True, before=(9.0, 0.01))
  assert scaling_curves.curves_of([tuned], "ade") == {}


def test_the_report_end_to_end_on_constructed_rows(tmp_path):
  sweep_rows.write_rows(tmp_path, _rows())
  out = tmp_path / "report"
  text = data_scaling_report.write_report(
      str(tmp_path),
      str(out),
      budget_config=sensor_budget_config.get_config(),
      draws=60,
  )
  assert (out / "data_scaling.md").read_text() == text
  assert (out / "figures" / "data_scaling.png").stat().st_size > 0
  assert "![data_scaling.png](figures/data_scaling.png)" in text
  # Every cell's steps, epochs and seeds.
  assert "| AV-grade | 0.25 | 3 | 1200 | 12.5 |" in text
  assert "- 0.25 h: AV-grade: 12 of 18 scenes end off the reference" in text
  payload = json.loads((out / "data_scaling.json").read_text())
  ade = payload["metrics"]["ade"]
  fit = ade["settings"]["AV-grade"]["fit"]
  np.testing.assert_allclose([fit["a"], fit["b"], fit["c"]], AV, atol=0.1)
  equivalent = ade["equivalent_hours"]
  dashcam, cut = equivalent["100 % dashcam"]["1"], equivalent["20 m / 70°"]["1"]
  assert dashcam["hours"] == pytest.approx((0.8 / 0.9) ** 2, rel=0.15)
  assert not dashcam["beyond_range"] and cut["beyond_range"]
  assert set(equivalent["20 m / 70°"]) == {"1", "2"}
  # The dashcam's equivalent hours priced by the sensor-budget cost model:
  # one dashcam (USD 200) and its hours at USD 2, per AV-grade hour matched.
  hours = dashcam["hours"]
  assert dashcam["usd_per_av_hour"][0] == pytest.approx(200.0 + 2.0 * hours)
  assert cut["usd_per_av_hour"] is None
  assert "n/a (no sensor cost: a cut of the AV-grade logs)" in text
  assert "beyond the range measured (0.25-2 h" in text
  # The sensor-budget report reads the same equivalent hours and prices
  # them with its own cost model (here: dashcams at USD 20 per hour).
  costs = sensor_budget_config.get_config()
  with costs.unlocked():
    costs.profiles.dashcam.driving_usd_per_hour = 20.0
  budget_report.write_report(
      costs,
      str(tmp_path),
      str(tmp_path / "budget"),
      scaling_path=str(out / "data_scaling.json"),
  )
  budget = (tmp_path / "budget" / "sensor_budget.md").read_text()
  assert "## Cost per AV-equivalent hour (data-scaling fits)" in budget
  priced = [l for l in budget.splitlines() if l.startswith("- 100 % dashcam")]
  assert len(priced) == 2  # at 1 h and at 2 h
  assert f"USD {200.0 + 20.0 * hours:,.0f} [" in priced[0]
  assert "20 m / 70°" not in budget.split("data-scaling fits)")[1]
  # Closed loop: fitted over the three measurable sizes only.
  assert payload["metrics"]["not_reached"]["settings"]["AV-grade"]["seeds"] == [
      0,
      3,
      3,
      3,
  ]


def test_the_command_writes_the_report(tmp_path):
  sweep_rows.write_rows(tmp_path, _rows())
  done = subprocess.run(
      [
          sys.executable,
          "-m",
          "experiments.data_scaling",
          f"--workdir={tmp_path}",
          f"--out={tmp_path / 'out'}",
          "--draws=20",
          "--nocosts",
      ],
      capture_output=True,
      text=True,
      check=False,
      timeout=300,
  )
  assert done.returncode == 0, done.stderr[-2000:]
  assert "# Data-scaling curves" in done.stdout
  assert "USD" not in done.stdout
  assert (tmp_path / "out" / "data_scaling.json").exists()


def test_a_workdir_without_rows_is_one_clear_error(tmp_path):
  with pytest.raises(FileNotFoundError, match="no result rows"):
    data_scaling_report.write_report(str(tmp_path))
