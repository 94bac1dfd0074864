"""When two configs describe the same run: stable hashes and named differences.

A result (a sweep row, a training workdir) belongs to the exact resolved config
that made it. Configs are compared in their JSON form (what `config.json` and the
sweep rows store), so a config read back from disk hashes and compares like the
one it was written from: tuples and lists are alike, inf is `Infinity`.
"""

from __future__ import annotations

import hashlib
import json
import math
from typing import Any, Iterable, Mapping

import ml_collections
import numpy as np

# Config sections that determine the weights of a pre-trained model (not the
# fine-tuning or evaluation settings).
TRAINING_SECTIONS = (
    "seed",
    "data",
    "degrade",
    "perturb",
    "raster",
    "model",
    "train",
)
# ... and of a fine-tuned one.
FINETUNE_SECTIONS = TRAINING_SECTIONS + ("finetune",)


# Fields added after results were made, at the value that reproduces what ran
# before they existed. At that value a field is left out of a config's identity
# (its JSON form, hashes and comparisons), so a row or a trained model made
# before the field existed still belongs to the config.
NEUTRAL_FIELDS = {
    # The hand-written loader is gone (only "grain" runs now), but the first
    # edition's rows were made with it before the field existed: this entry
    # keeps their identity reading as saved.
    "data.loader": "builtin",
    # Rows and runs made before the field were made on worlds of generator
    # version 4 (the second edition's first learning curves) or earlier (the
    # first edition's): both are told apart from version 5 on by it.
    "data.synthetic_generator_version": 4,
    "data.loader_workers": 0,
    "data.world_seeds": "shared",
    "eval.open_loop_frame_stride": 1,
    "perturb.solver": "lm_autodiff",
    "train.host_devices": 1,
}


# Fields that say where things are kept, not what is computed: generated data
# is a pure function of the other fields, so rows and trained models made with
# another cache folder (another machine, another session) are still the run's.
LOCATION_FIELDS = ("data.root",)
# Fields that say which files are written beside the metrics, not what the
# metrics are: left out of a config's identity like the location fields.
OUTPUT_FIELDS = ("eval.pictures",)
# Fields that say how often a run logs and saves, and how many checkpoints it
# keeps, not what its steps compute: a run resumed under other values takes
# the same steps (`train.run_config.check_workdir` accepts them), and a row
# does not depend on them. Left out of the identity like the location fields;
# doing so rehashed every config, once, with the study's second edition
# (`sweeps.results.EDITION`), whose first-edition rows keep their hashes.
BOOKKEEPING_FIELDS = (
    "train.log_every_steps",
    "train.checkpoint_every_steps",
    "train.keep_checkpoints",
)


# The version of the synthetic world generator whose worlds a run trains and
# is evaluated on (`synthetic.dataset.generate.GENERATOR_VERSION`): another
# version makes other scenes from the same seeds, so it is part of a run's
# identity. A run on given (L5) scenes uses no generator: for it the field is
# left out, whatever its value.
GENERATOR_FIELD = "data.synthetic_generator_version"


def _without(tree: dict, dotted: str, only_if=lambda value: True) -> None:
  """Deletes field `dotted` of a nested dict in place if present and `only_if`."""
  *path, name = dotted.split(".")
  node = tree
  for part in path:
    node = node.get(part) if isinstance(node, dict) else None
  if isinstance(node, dict) and name in node and only_if(node[name]):
    del node[name]


def without_neutral(tree: Mapping) -> dict:
  """A copy of a (nested) config dict without the `LOCATION_FIELDS`, the
  `OUTPUT_FIELDS`, the `BOOKKEEPING_FIELDS` and the `NEUTRAL_FIELDS` that
  hold their neutral value."""
  out = {}
  for key, value in tree.items():
    out[key] = without_neutral(value) if isinstance(value, Mapping) else value
  for dotted in LOCATION_FIELDS + OUTPUT_FIELDS + BOOKKEEPING_FIELDS:
    _without(out, dotted)
  for dotted, neutral in NEUTRAL_FIELDS.items():
    _without(out, dotted, lambda value, neutral=neutral: value == neutral)
  return out


def with_neutral_fields(flat: Mapping) -> dict:
  """Dotted fields of a saved config, with each `NEUTRAL_FIELDS` entry it
  lacks set to its neutral value: a config saved before a field existed ran
  at that value, whatever the field's default is now."""
  return {**NEUTRAL_FIELDS, **flat}


def stable_hash(payload) -> str:
  """12 hex digits of sha256 over the sorted-key JSON of `payload`."""
  text = json.dumps(payload, sort_keys=True, default=str)
  return hashlib.sha256(text.encode()).hexdigest()[:12]


def canonical(tree: Mapping) -> dict:
  """The config dict as its identity sees it: without the `NEUTRAL_FIELDS` at
  their neutral value, without the `GENERATOR_FIELD` of a run on L5 scenes,
  and without the sensor fleet (`degrade.fleet`, added
  after results were published) while it names no profile, or its unused
  profile slots, since neither changes what a run computes. So a default
  config hashes and compares as it did before these fields existed, and
  published rows stay its own.
  """
  out = without_neutral(tree)
  data = out.get("data")
  if (
      isinstance(data, Mapping)
      and data.get("source", "synthetic") != "synthetic"
  ):
    _without(out, GENERATOR_FIELD)
  degrade = out.get("degrade")
  if not isinstance(degrade, Mapping) or "fleet" not in degrade:
    return out
  degrade = dict(degrade)
  fleet = dict(degrade.pop("fleet"))
  used = len(fleet.get("names") or ()) or len(fleet.get("proportions") or ())
  if used:
    degrade["fleet"] = {
        k: v
        for k, v in fleet.items()
        if not (k.startswith("profile_") and int(k[len("profile_") :]) >= used)
    }
  out["degrade"] = degrade
  return out


def as_json(config: ml_collections.ConfigDict | Mapping) -> dict:
  """The config as a plain JSON dict (a dict passes through unchanged), in
  its `canonical` form."""
  if isinstance(config, ml_collections.ConfigDict):
    return canonical(json.loads(config.to_json_best_effort()))
  return canonical(config)


def config_hash(config: ml_collections.ConfigDict | Mapping) -> str:
  """Hash of every field of the resolved config."""
  return stable_hash(as_json(config))


def flatten(
    tree: Mapping, prefix: str = "", sequences: bool = False
) -> dict[str, Any]:
  """{"a": {"b": 1}} -> {"a.b": 1} (dotted keys, as overrides name fields).

  With `sequences`, lists, tuples and arrays are flattened too, by index:
  {"a": {"b": [1, 2]}} -> {"a.b.0": 1, "a.b.1": 2} (a metrics CSV's rows);
  without, they are values (a config's tuple field is one field).
  """
  flat = {}
  for key, value in tree.items():
    name = f"{prefix}{key}"
    if isinstance(value, Mapping):
      flat.update(flatten(value, name + ".", sequences))
    elif sequences and isinstance(value, (list, tuple, np.ndarray)):
      by_index = {str(i): v for i, v in enumerate(value)}
      flat.update(flatten(by_index, name + ".", sequences))
    else:
      flat[name] = value
  return flat


def sections(
    config: ml_collections.ConfigDict | Mapping, names: Iterable[str]
) -> dict:
  """The named top-level sections (or fields, e.g. "seed") of a config."""
  tree = as_json(config)
  return {name: tree[name] for name in names if name in tree}


def _same(a, b) -> bool:
  if (
      isinstance(a, float)
      and isinstance(b, float)
      and math.isnan(a)
      and math.isnan(b)
  ):
    return True
  return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


MISSING = "<absent>"


def differences(old: Mapping, new: Mapping) -> list[tuple[str, Any, Any]]:
  """(dotted key, old value, new value) of every field that differs, sorted;
  a field only one side has shows `MISSING` on the other."""
  flat_old, flat_new = flatten(as_json(old)), flatten(as_json(new))
  found = []
  for key in sorted(set(flat_old) | set(flat_new)):
    a, b = flat_old.get(key, MISSING), flat_new.get(key, MISSING)
    if not _same(a, b):
      found.append((key, a, b))
  return found


def describe_differences(
    found: list[tuple[str, Any, Any]],
    old_name: str = "was",
    new_name: str = "now",
    limit: int = 6,
) -> str:
  """ "train.max_steps: was 6, now -1; data.train_hours: was 0.02, now 0.2"
  (the first `limit`, then how many more). An absent `NEUTRAL_FIELDS` entry
  shows the value it stands for: "train.host_devices: was <absent: 1>, now 2".
  """

  def shown(key: str, value) -> str:
    if value == MISSING and key in NEUTRAL_FIELDS:
      return f"<absent: {NEUTRAL_FIELDS[key]!r}>"
    return repr(value)

  parts = [
      f"{key}: {old_name} {shown(key, a)}, {new_name} {shown(key, b)}"
      for key, a, b in found[:limit]
  ]
  if len(found) > limit:
    parts.append(f"and {len(found) - limit} more")
  return "; ".join(parts)
