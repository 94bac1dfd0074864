"""The environment of a test subprocess that sees N simulated CPU devices.

JAX fixes its device count when it starts, so a test of 2- or 4-device
behaviour runs its work in a fresh Python process with XLA asked for that
many host devices.
"""

import os
from typing import Mapping, Optional


def with_host_devices(
    count: int, base: Optional[Mapping[str, str]] = None
) -> dict[str, str]:
  """`base` (default os.environ) with XLA_FLAGS asking for `count` host CPU
  devices and JAX on CPU. The flag goes after any XLA_FLAGS already set, so it
  overrides a device count among them and keeps the rest."""
  env = dict(os.environ if base is None else base)
  env["XLA_FLAGS"] = (
      env.get("XLA_FLAGS", "")
      + f" --xla_force_host_platform_device_count={count}"
  ).strip()
  env["JAX_PLATFORMS"] = "cpu"
  return env
