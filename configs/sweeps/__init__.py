"""Sweeps: a base preset plus a list of cells, each a dict of config overrides.

Every sweep file's `get_config(preset)` returns the preset's config with a `sweep`
section: `name`, `seeds` (each cell runs once per seed; `DEFAULT_SEEDS`), `cells` (a tuple of
{"name": str, "overrides": {dotted key: value}}) and `report` (which findings of
the study the report checks). Run one with

  python -m experiments.sweep --config configs/sweeps/NAME.py:PRESET --workdir DIR
"""

import ml_collections

from configs import presets

# Every sweep runs these seeds unless told otherwise (--config.sweep.seeds, or
# --seed to run a subset): a seed changes the initialisation, the data order, the
# perturbation draws and the degradation noise, and the findings need >= 2 seeds
# per cell to measure training noise (`avplan_jax/sweeps/findings.py`).
DEFAULT_SEEDS = (0, 1, 2)


def make_sweep(preset: str, name: str, cells, seeds=DEFAULT_SEEDS, report=()):
  config = presets.get(preset or "cpu")
  with config.unlocked():
    config.sweep = ml_collections.ConfigDict(
        {
            "name": name,
            "preset": preset or "cpu",
            "seeds": tuple(seeds),
            "cells": tuple(cells),
            "report": tuple(report),
        }
    )
  config.lock()
  return config


def cell(name, **overrides):
  """A cell: keyword names use "__" for "." (degrade__range_m=20.0)."""
  return {
      "name": name,
      "overrides": {k.replace("__", "."): v for k, v in overrides.items()},
  }


def range_fov_name(range_m, fov_deg):
  range_part = "full" if range_m == float("inf") else f"{range_m:g}m"
  return f"range_{range_part}_fov_{fov_deg:g}"
