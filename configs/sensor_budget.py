r"""The cost model of `experiments.sensor_budget` (user-editable).

  python -m experiments.sensor_budget --config configs/sensor_budget.py \
      --results /tmp/mix --config.budget_usd=50000

A cell of a sensor sweep trained on H hours from a fleet with shares w_p. To
collect its w_p H hours of profile p in `collection_days` days at
`vehicle_hours_per_day` hours per vehicle and day takes
n_p = ceil(w_p H hours_scale / (vehicle_hours_per_day collection_days))
vehicles, and the data costs

  sum_p n_p sensor_usd_per_vehicle_p + w_p H hours_scale driving_usd_per_hour_p.

`hours_scale` maps the experiment's hours to the fleet's (1: as trained; a
small-scale sweep stands for a larger collection, e.g. 100). Per-profile costs
default to each profile module's COST (configs/sensors/), with its sources.
"""

import ml_collections

from configs import sensors


def get_config():
  config = ml_collections.ConfigDict()
  config.vehicle_hours_per_day = 8.0  # one shift of driving per vehicle and day
  config.collection_days = (
      30  # the data must be collected within this many days
  )
  config.hours_scale = 1.0  # fleet hours per hour of the experiment's data
  config.budget_usd = (
      0.0  # > 0: only cells that cost at most this are considered
  )
  # Metrics on the fronts (lower is better for both) and the figure's file.
  config.metrics = ("ade", "collision_rate")
  config.figure = "sensor_budget.png"
  config.profiles = ml_collections.ConfigDict()
  for name in sensors.NAMES:
    config.profiles[name] = ml_collections.ConfigDict(sensors.cost(name))
  config.lock()
  return config
