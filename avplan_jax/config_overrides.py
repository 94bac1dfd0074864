"""Applying dotted-key overrides to a locked ml_collections config.

Sweeps and presets are data: a dict such as {"degrade.range_m": 20.0} applied to a
base config. Every key must already exist and every value must have the field's
type, so a typo in a sweep fails before any training starts.
"""

from __future__ import annotations

from typing import Any, Mapping

import ml_collections


def apply_overrides(
    config: ml_collections.ConfigDict,
    overrides: Mapping[str, Any],
    where: str = "overrides",
) -> ml_collections.ConfigDict:
  """Returns a copy of `config` with `overrides` applied (the input is untouched).

  Args:
    config: a (locked) config.
    overrides: {"section.field": value}.
    where: named in error messages (e.g. the sweep cell).

  Raises:
    KeyError: a key does not exist (the message names it and the nearest section).
    TypeError: a value does not have the field's type.
  """
  out = ml_collections.ConfigDict(config.to_dict(), type_safe=True)
  out.lock()
  for key, value in overrides.items():
    *parents, leaf = key.split(".")
    node = out
    for depth, part in enumerate(parents):
      if part not in node:
        raise KeyError(
            f"{where}: unknown config key {key!r} "
            f"(no section {'.'.join(parents[:depth + 1])!r})"
        )
      node = node[part]
    if not isinstance(node, ml_collections.ConfigDict) or leaf not in node:
      raise KeyError(f"{where}: unknown config key {key!r}")
    old = node[leaf]
    if isinstance(old, (list, tuple)) and isinstance(value, list):
      value = type(old)(value)
    try:
      node[leaf] = value
    except TypeError as e:
      raise TypeError(
          f"{where}: {key!r} expects {type(old).__name__}, got "
          f"{value!r} ({e})"
      ) from e
  return out
