r"""Evaluates a saved checkpoint of a training run on AV-grade validation data.

  python -m experiments.evaluate --workdir /tmp/avplan [--checkpoint 500] \
      [--data /path/to/val.zarr] [--output_dir DIR] \
      [--override eval.influence=true --override eval.closed_loop_scenes=-1]

Reads `{workdir}/config.json` and `{workdir}/checkpoints/` as the training loop
left them; `--data` is an L5-layout dataset (real L5 or synthetic; default: the
run's own validation set). `--override KEY=VALUE` changes a field of the saved
config (VALUE in JSON: true, 4, 0.5, "text"), e.g. which evaluations run. Writes
metrics.json, metrics.csv, step_error.csv, closed_loop_scenes.csv and PNG figures
to `{workdir}/eval/step_{step}/` (or --output_dir) and prints the headline
metrics.
"""

from absl import app
from absl import flags
from absl import logging

from avplan_jax.evaluation import run

_WORKDIR = flags.DEFINE_string("workdir", None, "Training run folder.",
                               required=True)
_CHECKPOINT = flags.DEFINE_integer("checkpoint", None,
                                   "Checkpoint step (default: the latest).")
_DATA = flags.DEFINE_string("data", None, "L5-layout validation dataset.")
_OUTPUT_DIR = flags.DEFINE_string("output_dir", None, "Where outputs go.")
_OVERRIDE = flags.DEFINE_multi_string(
    "override", [], "KEY=VALUE change to the saved config, e.g. eval.influence=true.")


def main(argv):
  if not flags.FLAGS["verbosity"].present:
    # Library INFO logs (orbax, tfds) drown the progress bars; --verbosity=0
    # shows them.
    logging.set_verbosity(logging.WARNING)
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  metrics = run.evaluate_checkpoint(
      _WORKDIR.value, _CHECKPOINT.value, _DATA.value, _OUTPUT_DIR.value,
      overrides=run.parse_overrides(_OVERRIDE.value))
  print(run.headline(metrics))


if __name__ == "__main__":
  app.run(main)
