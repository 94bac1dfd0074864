r"""Named sensor profiles: error models and what a vehicle carrying them costs.

Each module of this package is one profile: `PROFILE`, the fields of
`configs.base.sensor_profile()` it changes (its error model, with the source of
every number), and `COST`, what fitting and driving a vehicle with it costs
(read by `experiments.sensor_budget`, never by training). Add a profile by
adding a module and its name to `NAMES`.

A training run uses profiles through `config.degrade.fleet`:

  from configs import sensors
  overrides = sensors.mix_overrides({"av_lidar_suite": 0.1, "dashcam": 0.9})

or from the command line, configs/sensor_fleet.py:

  python -m experiments.train --workdir /tmp/mix \
      --config configs/sensor_fleet.py:av_lidar_suite=0.1,dashcam=0.9
"""

import importlib

NAMES = ("av_lidar_suite", "camera_radar", "stereo_camera", "dashcam")
MAX_PROFILES = 3  # profile_0 .. profile_2 of config.degrade.fleet


def _module(name):
  if name not in NAMES:
    raise KeyError(f"unknown sensor profile {name!r}; known: {NAMES}")
  return importlib.import_module(f"configs.sensors.{name}")


def profile(name) -> dict:
  """The profile's fields (those it changes from the identity)."""
  return dict(_module(name).PROFILE)


def cost(name) -> dict:
  """{"sensor_usd_per_vehicle", "driving_usd_per_hour"} of the profile."""
  return dict(_module(name).COST)


def mix_overrides(shares) -> dict:
  """Dotted overrides of `config.degrade.fleet` for {name: share} (in order).

  Raises:
    KeyError: an unknown profile. ValueError: more than `MAX_PROFILES`.
  """
  shares = dict(shares)
  if len(shares) > MAX_PROFILES:
    raise ValueError(
        f"at most {MAX_PROFILES} profiles in a fleet, got " f"{list(shares)}"
    )
  overrides = {
      "degrade.fleet.names": tuple(shares),
      "degrade.fleet.proportions": tuple(float(v) for v in shares.values()),
  }
  for k, name in enumerate(shares):
    for field, value in profile(name).items():
      overrides[f"degrade.fleet.profile_{k}.{field}"] = value
  return overrides
