r"""Sensor mixes: which fleet, and how much of its data, buys the best planner.

Cells: each single profile of configs/sensors/ at the preset's hours; AV-grade
+ dashcam mixes (10/90, 50/50); and the cheap profiles at 4x the hours (more
cheap data against less good data). The budget report reads the results:

  python -m experiments.sweep --config configs/sweeps/sensor_mix.py:cpu --workdir /tmp/mix
  python -m experiments.sensor_budget --config configs/sensor_budget.py \
      --results /tmp/mix
"""

from configs import presets
from configs import sensors
from configs.sweeps import make_sweep

SINGLE = sensors.NAMES
MIXES = (
    {"av_lidar_suite": 0.1, "dashcam": 0.9},
    {"av_lidar_suite": 0.5, "dashcam": 0.5},
)
MORE_DATA = (("dashcam", 4.0), ("camera_radar", 4.0))


def mix_name(shares, hours_factor=1.0):
  """E.g. "av_lidar_suite_10__dashcam_90" (+ "__4x")."""
  name = "__".join(f"{k}_{round(100 * v):d}" for k, v in shares.items())
  return name + (f"__{hours_factor:g}x" if hours_factor != 1.0 else "")


def mix_cell(shares, hours):
  return {
      "name": mix_name(shares),
      "overrides": {
          **sensors.mix_overrides(shares),
          "data.train_hours": float(hours),
      },
  }


def cells(base_hours):
  out = [mix_cell({name: 1.0}, base_hours) for name in SINGLE]
  out += [mix_cell(shares, base_hours) for shares in MIXES]
  for name, factor in MORE_DATA:
    cell = mix_cell({name: 1.0}, factor * base_hours)
    cell["name"] = mix_name({name: 1.0}, factor)
    out.append(cell)
  return out


def get_config(preset="cpu"):
  hours = presets.get(preset or "cpu").data.train_hours
  return make_sweep(preset, "sensor_mix", cells(hours))
