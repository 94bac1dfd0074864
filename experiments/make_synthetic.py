r"""Generates a synthetic L5-layout dataset of expert driving.

  python -m experiments.make_synthetic --hours 1 --seed 0 \
      --out /tmp/avplan_data/synthetic_train

Writes DIR/scenes.zarr, DIR/road_map.json, DIR/synthetic.json and
DIR/expert_events.json. An interrupted run continues where it stopped when run
again with the same arguments (see `avplan_jax.synthetic.dataset.generate`).
"""

from absl import app
from absl import flags

from avplan_jax import cli
from avplan_jax.synthetic.dataset import generate

_HOURS = flags.DEFINE_float(
    "hours",
    None,
    "Hours of driving (1 h = 144 scenes of 248 frames).",
    lower_bound=0.0,
)
_OUT = flags.DEFINE_string("out", None, "Output folder.")
_SEED = flags.DEFINE_integer("seed", 0, "Dataset seed (also picks the city).")
_BLOCK_SCENES = flags.DEFINE_integer(
    "block_scenes",
    generate.BLOCK_SCENES,
    "Scenes simulated together (memory vs. speed).",
    lower_bound=1,
)
_WORKERS = flags.DEFINE_integer(
    "workers",
    None,
    "Parallel processes (default: up to 2 CPUs).",
    lower_bound=1,
)
flags.mark_flags_as_required(["hours", "out"])


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  path = generate.generate_dataset(
      _OUT.value,
      _HOURS.value,
      _SEED.value,
      block_scenes=_BLOCK_SCENES.value,
      workers=_WORKERS.value,
  )
  print(path)


if __name__ == "__main__":
  # The generator is numpy only: no JAX to import, no compilation cache.
  cli.run(main, compiles=False)
