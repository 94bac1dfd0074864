"""A training workdir's config: written once it is known valid, read back, and
the rule that a workdir belongs to one config.

`{workdir}/config.json` holds the resolved config that trained the checkpoints
beside it. Rerunning on the workdir resumes (or finds the run finished) only with
a config equal to it in every field that shapes the weights of the phase
(`config_identity.TRAINING_SECTIONS`, plus `finetune` for a fine-tuning run);
evaluation fields may change, and so may how often the run logs and saves
(`config_identity.BOOKKEEPING_FIELDS`: the steps already taken do not depend on
them). Anything else is refused with the differing fields named, so a finished
run can never be relabelled as another one.
"""

from __future__ import annotations

import json
import os
import shutil

import ml_collections

from avplan_jax import config_identity
from avplan_jax import config_overrides

CONFIG_FILE = "config.json"
# What a training run writes into its workdir (removed by `discard_run`).
RUN_OUTPUTS = (
    "config.json",
    "metrics.jsonl",
    "tensorboard",
    "checkpoints",
    "eval",
    "finetune",
)


class WorkdirConfigError(ValueError):
  """The workdir holds a run of another config (or one that cannot be checked)."""


def config_path(workdir: str) -> str:
  return os.path.join(os.path.abspath(workdir), CONFIG_FILE)


def save_config(config: ml_collections.ConfigDict, workdir: str) -> None:
  """Writes the resolved config to workdir/config.json (atomically)."""
  path = config_path(workdir)
  tmp = f"{path}.tmp.{os.getpid()}"
  with open(tmp, "w", encoding="utf-8") as f:
    f.write(config.to_json_best_effort(indent=2, sort_keys=True))
  os.replace(tmp, path)


def load_run_config(workdir: str) -> ml_collections.ConfigDict:
  """The resolved config a training run saved as `{workdir}/config.json`.

  It is applied over the current base config, so fields added since the run
  keep their defaults (those of `config_identity.NEUTRAL_FIELDS` take their
  neutral value, the one the run had), and a field the base no longer has is
  an error.

  Raises:
    FileNotFoundError: no config.json (naming the path).
    ValueError: unreadable JSON, or keys/types that do not fit the base config.
  """
  from configs import base  # pylint: disable=g-import-not-at-top

  path = config_path(workdir)
  if not os.path.isfile(path):
    raise FileNotFoundError(
        f"{path}: not found; --workdir must be a training run's folder"
    )
  try:
    with open(path, encoding="utf-8") as f:
      saved = json.load(f)
  except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
    raise ValueError(f"{path}: cannot read the run's config: {e}") from e
  if not isinstance(saved, dict):
    raise ValueError(
        f"{path}: expected a JSON object, found " f"{type(saved).__name__}"
    )
  try:
    return config_overrides.apply_overrides(
        base.get_config(),
        config_identity.with_neutral_fields(config_identity.flatten(saved)),
        where=path,
    )
  except (KeyError, TypeError) as e:
    raise ValueError(
        f"{path} does not fit configs/base.py: " f"{e.args[0] if e.args else e}"
    ) from e


def identity_sections(finetune: bool) -> tuple[str, ...]:
  """The config sections a workdir of this phase must agree on."""
  return (
      config_identity.FINETUNE_SECTIONS
      if finetune
      else config_identity.TRAINING_SECTIONS
  )


def generator_change(
    saved: ml_collections.ConfigDict, config: ml_collections.ConfigDict
) -> str | None:
  """How the synthetic worlds of a saved run and of `config` differ in
  generator version ("trained on synthetic worlds of generator version 4
  (...), this run's are version 5"), or None when they do not, or when
  either trains on L5 scenes (no generator)."""
  if saved.data.source != "synthetic" or config.data.source != "synthetic":
    return None
  field = config_identity.GENERATOR_FIELD
  then = saved.data.synthetic_generator_version
  now = config.data.synthetic_generator_version
  if then == now:
    return None
  return (
      f"trained on synthetic worlds of generator version {then} ({field}), "
      f"this run's are version {now}"
  )


def check_workdir(
    config: ml_collections.ConfigDict, workdir: str, finetune: bool = False
) -> None:
  """Passes if `workdir` is new, or holds a run of this config (to resume).

  Raises:
    WorkdirConfigError: the saved run trained on synthetic worlds of another
      generator version (`generator_change`), the saved config differs in a
      field that shapes the weights (naming each such field with both
      values), the saved config is
      unreadable, or there are checkpoints but no config.json.
  """
  workdir = os.path.abspath(workdir)
  path = config_path(workdir)
  hint = (
      "use another --workdir, or --overwrite to discard the run in it and "
      "train afresh"
  )
  if not os.path.exists(path):
    checkpoints = os.path.join(workdir, "checkpoints")
    if os.path.isdir(checkpoints) and os.listdir(checkpoints):
      raise WorkdirConfigError(
          f"{checkpoints} holds checkpoints but {path} is missing, so which "
          f"config made them cannot be checked; {hint}"
      )
    return
  try:
    saved = load_run_config(workdir)
  except (FileNotFoundError, ValueError) as e:
    raise WorkdirConfigError(f"{e}; {hint}") from e
  moved = generator_change(saved, config)
  if moved:
    raise WorkdirConfigError(f"{workdir} holds a run {moved}; {hint}")
  names = identity_sections(finetune)
  found = config_identity.differences(
      config_identity.sections(saved, names),
      config_identity.sections(config, names),
  )
  if found:
    raise WorkdirConfigError(
        f"{workdir} holds a run of another config ("
        + config_identity.describe_differences(found, "workdir", "this run")
        + f"); {hint}"
    )


def discard_run(workdir: str) -> list[str]:
  """Removes what a training run wrote into `workdir` (`RUN_OUTPUTS`); other
  files stay. Returns the paths removed."""
  removed = []
  for name in RUN_OUTPUTS:
    path = os.path.join(os.path.abspath(workdir), name)
    if os.path.isdir(path):
      shutil.rmtree(path)
    elif os.path.exists(path):
      os.remove(path)
    else:
      continue
    removed.append(path)
  return removed
