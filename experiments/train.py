r"""Trains a planner (and, if config.finetune.enabled, fine-tunes it).

  python -m experiments.train --config configs/presets/cpu.py --workdir /tmp/run
  python -m experiments.train --config configs/base.py --workdir /tmp/run \
      --config.degrade.range_m=40 --config.finetune.enabled=true

Writes config.json, metrics.jsonl and checkpoints/ to the workdir (fine-tuning:
to WORKDIR/finetune) and resumes from them when rerun. On a cluster, start one
process per host: `jax.distributed` is initialised from the environment (see
`avplan_jax.train.sharding.initialize_distributed`). Evaluate with
`python -m experiments.evaluate --workdir ...`.
"""

import os

from absl import app
from absl import flags
from absl import logging
from ml_collections import config_flags

from avplan_jax.train import loop
from avplan_jax.train import sharding

_CONFIG = config_flags.DEFINE_config_file(
    "config", None, "Config file (configs/...py[:PRESET]).", lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", None, "Output folder of the run.")
flags.mark_flags_as_required(["config", "workdir"])

FINETUNE_FOLDER = "finetune"


def _training_batches(config, finetune: bool):
  """The one place where data enters: the batch source of a phase."""
  from avplan_jax.data import provision  # pylint: disable=g-import-not-at-top
  return provision.training_batches(config, finetune=finetune)


def main(argv):
  if not flags.FLAGS["verbosity"].present:
    # Library INFO logs (orbax, tfds) drown the progress bars; --verbosity=0
    # shows them.
    logging.set_verbosity(logging.WARNING)
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  if not flags.FLAGS["verbosity"].present:
    # Orbax reports every save step at INFO; progress is on the tqdm bar.
    logging.set_verbosity(logging.WARNING)
  sharding.initialize_distributed()
  config, workdir = _CONFIG.value, _WORKDIR.value
  loop.train_and_evaluate(config, workdir,
                          _training_batches(config, finetune=False))
  if config.finetune.enabled:
    loop.finetune(config, os.path.join(workdir, FINETUNE_FOLDER), workdir,
                  _training_batches(config, finetune=True))


if __name__ == "__main__":
  app.run(main)
