"""The sensor budget: costs, Pareto fronts on constructed inputs, the report."""

import json
import math
import os
import subprocess
import sys

import pytest

from avplan_jax.sweeps import run_groups
from avplan_jax.sweeps import sensor_budget
from configs import sensor_budget as budget_config_lib
from configs import sensors
from tests import sweep_rows

REPO_ROOT = os.path.dirname(
    os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
)
SCENE_OFFSETS = [-0.2, -0.1, 0.0, 0.1, 0.2, 0.05, -0.05, 0.15]


def test_pareto_front_known_answer():
  costs = [1.0, 2.0, 3.0, 4.0, 5.0, 2.0, 6.0]
  values = [5.0, 3.0, 4.0, 1.0, 1.0, 3.0, math.nan]
  # 2 is beaten by 1 (cheaper, lower); 4 by 3 (same value, cheaper); 5 ties
  # 1 exactly and stays; 6 has no value.
  assert sensor_budget.pareto_front(costs, values) == [0, 1, 5, 3]
  assert sensor_budget.pareto_front([3.0, 1.0], [1.0, 2.0]) == [1, 0]
  assert sensor_budget.pareto_front([], []) == []


def test_collection_cost_counts_vehicles_and_hours():
  config = budget_config_lib.get_config()
  with config.unlocked():
    config.vehicle_hours_per_day, config.collection_days = 8.0, 10
    config.hours_scale = 100.0
  fleet = sensor_budget.Fleet(("av_lidar_suite", "dashcam"), (0.1, 0.9), 2.0)
  cost = sensor_budget.collection_cost(fleet, config)
  # 200 fleet hours: 20 h of AV (1 vehicle of 80 h), 180 h of dashcam (3).
  assert cost.vehicles == {"av_lidar_suite": 1, "dashcam": 3}
  av, cam = sensors.cost("av_lidar_suite"), sensors.cost("dashcam")
  expected = (
      1 * av["sensor_usd_per_vehicle"]
      + 20 * av["driving_usd_per_hour"]
      + 3 * cam["sensor_usd_per_vehicle"]
      + 180 * cam["driving_usd_per_hour"]
  )
  assert cost.total_usd == pytest.approx(expected)
  assert cost.fleet_hours == pytest.approx(200.0)
  with pytest.raises(KeyError, match="nope"):
    sensor_budget.collection_cost(
        sensor_budget.Fleet(("nope",), (1.0,), 1.0), config
    )


def _fleet_row(
    cell, seed, ade, shares, hours=1.0, collision_rate=0.01, **kwargs
):
  row = sweep_rows.row(
      cell,
      seed,
      ade,
      collision_rate,
      hours=hours,
      scene_offsets=SCENE_OFFSETS,
      **kwargs,
  )
  if shares is not None:
    row["config"]["degrade"]["fleet"]["names"] = list(shares)
    row["config"]["degrade"]["fleet"]["proportions"] = list(shares.values())
  return row


def _rows(av_ade, cam_ade, seed_spread=0.01):
  """Three seeds each: AV-grade (dear), dashcam (cheap), a 20 m cut (no cost)."""
  rows = []
  for seed, offset in enumerate((-seed_spread, 0.0, seed_spread)):
    rows.append(_fleet_row("av", seed, av_ade + offset, None))
    rows.append(
        _fleet_row(
            "cam", seed, cam_ade + offset, {"dashcam": 1.0}, collision_rate=0.02
        )
    )
    rows.append(_fleet_row("cut", seed, 1.0, None, range_m=20.0))
  return rows


def test_row_fleet_reads_the_config():
  rows = _rows(0.5, 1.0)
  assert sensor_budget.row_fleet(rows[0]) == sensor_budget.Fleet(
      ("av_lidar_suite",), (1.0,), 1.0
  )
  assert sensor_budget.row_fleet(rows[1]).names == ("dashcam",)
  assert sensor_budget.row_fleet(rows[2]) is None


def test_clear_difference_is_resolved_and_confident():
  config = budget_config_lib.get_config()
  cells, skipped = sensor_budget.cells_of(_rows(0.5, 1.0), config)
  assert skipped == ["cut"]
  steps = sensor_budget.front_steps(cells, "ade")
  assert [s.cell for s in steps] == ["cam", "av"]
  assert [s.verdict for s in steps] == ["cheapest", "resolved"]
  assert steps[1].difference.estimate == pytest.approx(-0.5)
  certainty, text = sensor_budget.recommendation(cells, ("ade",), 0.0)
  assert certainty == "confident"
  assert "av" in text and "resolved" not in text  # prose, not the verdict word
  # A budget below the AV fleet's cost picks the dashcam.
  cam_cost = {c.name: c.cost.total_usd for c in cells}["cam"]
  certainty, text = sensor_budget.recommendation(cells, ("ade",), cam_cost)
  assert "from cam" in text and certainty == "confident"


def test_overlapping_intervals_are_inconclusive():
  config = budget_config_lib.get_config()
  # 1 mm apart with 10 cm of seed noise: the dearer point is not shown better.
  cells, _ = sensor_budget.cells_of(_rows(0.999, 1.0, seed_spread=0.1), config)
  steps = sensor_budget.front_steps(cells, "ade")
  assert steps[-1].verdict == "inconclusive"
  certainty, text = sensor_budget.recommendation(cells, ("ade",), 0.0)
  assert certainty == "inconclusive"
  assert "cheaper cam may do as well" in text


def test_command_writes_the_report(tmp_path):
  sweep_rows.write_rows(tmp_path, _rows(0.5, 1.0))
  out = tmp_path / "report"
  done = subprocess.run(
      [
          sys.executable,
          "-m",
          "experiments.sensor_budget",
          "--config",
          "configs/sensor_budget.py",
          f"--results={tmp_path}",
          f"--out={out}",
          "--config.budget_usd=1e9",
      ],
      capture_output=True,
      text=True,
      cwd=REPO_ROOT,
      timeout=240,
  )
  assert done.returncode == 0, done.stdout + done.stderr
  assert "Certainty: confident" in done.stdout
  payload = json.loads((out / "sensor_budget.json").read_text())
  assert payload["certainty"] == "confident"
  assert [s["cell"] for s in payload["fronts"]["ade"]] == ["cam", "av"]
  assert payload["skipped"] == ["cut"]
  assert (out / "sensor_budget.png").stat().st_size > 0
  assert "| av |" in (out / "sensor_budget.md").read_text()


def test_fleets_are_their_own_training_settings():
  av, cam, _ = _rows(0.5, 1.0)[:3]
  setting_av, setting_cam = (run_groups.setting_of(r) for r in (av, cam))
  assert setting_av.perception.is_av_grade
  assert setting_cam.perception.fleet == (("dashcam", 1.0),)
  assert not setting_cam.perception.is_av_grade
  assert setting_cam.perception.label() == "100 % dashcam"
