"""Sweeps: a base preset plus a list of cells, each a dict of config overrides.

Every sweep file's `get_config(preset)` returns the preset's config with a `sweep`
section: `name`, `seeds` (each cell runs once per seed; `DEFAULT_SEEDS`), `cells` (a tuple of
{"name": str, "overrides": {dotted key: value}}), `report` (which findings of
the study the report checks) and `criteria_edition` (the verdict criteria's
edition, default the current one; `--config.sweep.criteria_edition=1` for the
first edition's) and `remake` (the `--config` argument that makes this sweep
again, which the SLURM dry run's "same as" commands name). Run one with

  python -m experiments.sweep --config configs/sweeps/NAME.py:PRESET --workdir DIR
"""

import ml_collections

from avplan_jax.sweeps import findings
from configs import presets

# Every sweep runs these seeds unless told otherwise (--config.sweep.seeds, or
# --seed to run a subset): a seed changes the initialisation, the data order, the
# perturbation draws and the degradation noise, and the findings need >= 2 seeds
# per cell to measure training noise (`avplan_jax/sweeps/findings.py`).
DEFAULT_SEEDS = (0, 1, 2)


def make_sweep(
    preset: str,
    name: str,
    cells,
    seeds=DEFAULT_SEEDS,
    report=(),
    criteria_edition=findings.CRITERIA_EDITION,
    base=None,
    remake=None,
):
  """The preset's config with the sweep section (see the module docstring).

  `base`: the config the cells apply to, in place of the preset's (the
  second edition's: the preset at its own scale, `second_edition.py`);
  `preset` then names only the preset it was made from.

  `criteria_edition`: the edition of the verdict criteria its reports judge
  its rows by (`avplan_jax/sweeps/findings.py`); every row it makes records it,
  so rows made before the field existed (the first edition's, results/) keep
  edition 1 whatever a sweep file says now.

  `remake`: the `experiments.sweep --config` argument that builds this very
  sweep config (default `configs/sweeps/NAME.py:PRESET`, right for a sweep
  file named after its sweep); a sweep built from another base says how to
  build it again (`second_edition.remake_spec`). The library cannot import
  configs/, so this is how a cluster job's "same as" command names it.
  """
  config = (
      presets.get(preset or "cpu")
      if base is None
      else base.copy_and_resolve_references()
  )
  with config.unlocked():
    config.sweep = ml_collections.ConfigDict(
        {
            "name": name,
            "preset": preset or "cpu",
            "seeds": tuple(seeds),
            "cells": tuple(cells),
            "report": tuple(report),
            "criteria_edition": int(criteria_edition),
            "remake": remake or f"configs/sweeps/{name}.py:{preset or 'cpu'}",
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
