"""Expanding a sweep config into runs, and the identities that let runs be reused.

A *run* is one (cell, seed). Its resolved config is the sweep's base config with the
cell's overrides and the seed applied. Two runs that would train the same model
(same data, degradation, perturbation, raster, model and training fields) share one
training directory, keyed by a hash of those fields; fine-tuning and evaluation
settings do not enter that key, so `range_20m_fov_70` and `range_20m_fov_70_ft`
train the base model once. A result row, in contrast, belongs to the whole resolved
config (`Run.config_hash`): a row made by any other config is never reused.
"""

from __future__ import annotations

import collections
import dataclasses

import ml_collections

from avplan_jax import config_identity
from avplan_jax.config_overrides import apply_overrides

# Config sections that determine the trained base model.
TRAINING_SECTIONS = config_identity.TRAINING_SECTIONS


@dataclasses.dataclass(frozen=True)
class Run:
  """One (cell, seed) of a sweep with its resolved config."""

  cell: str
  seed: int
  config: ml_collections.ConfigDict

  @property
  def name(self) -> str:
    return f"{self.cell}__seed{self.seed}"

  @property
  def config_hash(self) -> str:
    """Hash of the whole resolved config: a result row is this run's only if
    it was made by a config of this hash."""
    return config_identity.config_hash(self.config)


def training_key(config: ml_collections.ConfigDict) -> str:
  """Hash of the fields that determine the base model (not fine-tune or eval)."""
  as_dict = config_identity.canonical(config.to_dict())
  return config_identity.stable_hash({k: as_dict[k] for k in TRAINING_SECTIONS})


def finetune_key(config: ml_collections.ConfigDict) -> str:
  """Hash of the training fields plus the fine-tuning fields."""
  as_dict = config_identity.canonical(config.to_dict())
  return config_identity.stable_hash(
      [training_key(config), as_dict["finetune"]]
  )


def base_config(
    sweep_config: ml_collections.ConfigDict,
) -> ml_collections.ConfigDict:
  """The sweep's config without its `sweep` section (what the library reads)."""
  as_dict = sweep_config.to_dict()
  as_dict.pop("sweep", None)
  config = ml_collections.ConfigDict(as_dict)
  config.lock()
  return config


# Expansions kept by `expand`, by the sweep config's hash: a study's plan,
# budget, published-row pickup and cluster jobs each expand the same ~15
# sweeps, and building the runs' configs (two ConfigDicts per run) made 127
# expansions 25 of the 30 s of the second edition's cluster dry run.
_EXPANSIONS_KEPT = 64
_expansions: collections.OrderedDict[str, tuple[Run, ...]] = (
    collections.OrderedDict()
)


def expand(sweep_config: ml_collections.ConfigDict) -> list[Run]:
  """All runs of a sweep, cells in order, seeds inner. Validates every cell.

  A sweep config whose fields equal one expanded before gets the same `Run`s
  again (in a new list): their configs are shared, so treat them as
  read-only and derive a changed config with `apply_overrides`, which copies.
  """
  key = config_identity.config_hash(sweep_config)
  if key in _expansions:
    _expansions.move_to_end(key)
  else:
    _expansions[key] = tuple(_expand(sweep_config))
    if len(_expansions) > _EXPANSIONS_KEPT:
      _expansions.popitem(last=False)
  return list(_expansions[key])


def _expand(sweep_config: ml_collections.ConfigDict) -> list[Run]:
  """`expand` without the memo: builds every run's config."""
  base = base_config(sweep_config)
  names = [c["name"] for c in sweep_config.sweep.cells]
  duplicates = {n for n in names if names.count(n) > 1}
  if duplicates:
    raise ValueError(
        f"sweep {sweep_config.sweep.name!r}: duplicate cell names "
        f"{sorted(duplicates)}"
    )
  runs = []
  for cell in sweep_config.sweep.cells:
    config = apply_overrides(
        base,
        cell["overrides"],
        f"sweep {sweep_config.sweep.name!r} cell {cell['name']!r}",
    )
    for seed in sweep_config.sweep.seeds:
      # degrade.seed stays as the cell has it: unpinned (-1), it follows seed.
      seeded = apply_overrides(config, {"seed": int(seed)})
      runs.append(Run(cell=cell["name"], seed=int(seed), config=seeded))
  return runs
