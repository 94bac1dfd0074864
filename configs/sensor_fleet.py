r"""A training run on a mixed sensor fleet: profile shares in the config argument.

  python -m experiments.train --workdir /tmp/mix \
      --config configs/sensor_fleet.py:av_lidar_suite=0.1,dashcam=0.9

Profiles are those of configs/sensors/ (at most 3); the shares must sum to 1.
Without an argument this is configs/base.py unchanged.
"""

from avplan_jax.config_overrides import apply_overrides
from configs import base
from configs import sensors


def parse_shares(arg: str) -> dict:
  """ "a=0.1,b=0.9" -> {"a": 0.1, "b": 0.9}; ValueError names a bad part."""
  shares = {}
  for part in filter(None, (arg or "").split(",")):
    name, sep, value = part.partition("=")
    if not sep:
      raise ValueError(f"sensor_fleet: expected NAME=SHARE, got {part!r}")
    shares[name.strip()] = float(value)
  return shares


def get_config(arg=""):
  config = base.get_config()
  shares = parse_shares(arg)
  if not shares:
    return config
  return apply_overrides(
      config, sensors.mix_overrides(shares), where="configs/sensor_fleet.py"
  )
