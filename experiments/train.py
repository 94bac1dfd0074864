r"""Trains a planner (and, if config.finetune.enabled, fine-tunes it).

  python -m experiments.train --config configs/presets/cpu.py --workdir /tmp/run
  python -m experiments.train --config configs/base.py --workdir /tmp/run \
      --config.degrade.range_m=40 --config.finetune.enabled=true

Writes config.json, metrics.jsonl (and TensorBoard event files in tensorboard/)
and checkpoints/ to the workdir (fine-tuning:
to WORKDIR/finetune). Ctrl-C or SIGTERM (SLURM) stops it after the step in
flight with a checkpoint, exiting 130 / 143. Rerun with the same config, it
resumes (or finds the run finished); with a config that differs in a field shaping the weights it stops,
naming those fields, before any data is made (--overwrite discards the old run
and trains afresh). On a cluster, start one process per host: `jax.distributed`
is initialised from the environment (see
`avplan_jax.train.sharding.initialize_distributed`). Evaluate with
`python -m experiments.evaluate --workdir ...`.
"""

import os

from absl import app
from absl import flags
from ml_collections import config_flags

from avplan_jax import cli
from avplan_jax.data import folders
from avplan_jax.train import host_devices
from avplan_jax.train import loop
from avplan_jax.train import run_config
from avplan_jax.train import sharding

_CONFIG = config_flags.DEFINE_config_file(
    "config", None, "Config file (configs/...py[:PRESET]).", lock_config=True
)
_WORKDIR = flags.DEFINE_string("workdir", None, "Output folder of the run.")
_OVERWRITE = flags.DEFINE_bool(
    "overwrite",
    False,
    "Delete the run already in --workdir (config.json, metrics.jsonl, "
    "checkpoints/, eval/, finetune/) and train afresh. Without it, a workdir "
    "of another config is refused.",
)
flags.mark_flags_as_required(["config", "workdir"])

FINETUNE_FOLDER = "finetune"


def _training_batches(config, finetune: bool):
  """The one place where data enters: the batch source of a phase."""
  from avplan_jax.workflows import provision  # pylint: disable=g-import-not-at-top

  return provision.training_batches(config, finetune=finetune)


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  config, workdir = _CONFIG.value, os.path.abspath(_WORKDIR.value)
  host_devices.request(config.train.host_devices)  # before JAX starts
  sharding.initialize_distributed()
  finetune_dir = os.path.join(workdir, FINETUNE_FOLDER)
  # Before --overwrite deletes anything, and before any data is made.
  folders.check_writable(workdir, "--workdir")
  if _OVERWRITE.value:
    for path in run_config.discard_run(workdir):
      print(f"removed {path}")
  # Before any data is made: a workdir of another config is refused.
  run_config.check_workdir(config, workdir)
  if config.finetune.enabled:
    run_config.check_workdir(config, finetune_dir, finetune=True)
  loop.train_and_evaluate(
      config, workdir, _training_batches(config, finetune=False)
  )
  final = workdir
  if config.finetune.enabled:
    loop.finetune(
        config, finetune_dir, workdir, _training_batches(config, finetune=True)
    )
    final = finetune_dir
  print(
      f"config:      {run_config.config_path(final)}\n"
      f"metrics:     {os.path.join(final, loop.METRICS_FILE)}\n"
      f"tensorboard: tensorboard --logdir {loop.tensorboard_dir(final)}"
      "  (pip install -e '.[tensorboard]')\n"
      f"checkpoints: {loop.checkpoint_dir(final)}\n"
      f"evaluate:    python -m experiments.evaluate --workdir {final}"
  )


if __name__ == "__main__":
  cli.run(main)
