r"""Generates a synthetic L5-layout dataset of expert driving.

  python -m experiments.make_synthetic --hours 1 --seed 0 \
      --out /tmp/avplan_data/synthetic_train

Writes DIR/scenes.zarr, DIR/road_map.json, DIR/synthetic.json and
DIR/expert_events.json. An interrupted run continues where it stopped when run
again with the same arguments (see `avplan_jax.synthetic.generate`).
"""

import argparse

from avplan_jax.synthetic import generate


def main(argv=None) -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--hours", type=float, required=True,
                      help="hours of driving (1 h = 144 scenes of 248 frames)")
  parser.add_argument("--out", required=True, help="output folder")
  parser.add_argument("--seed", type=int, default=0,
                      help="dataset seed (also picks the city)")
  parser.add_argument("--block-scenes", type=int, default=16,
                      help="scenes simulated together (memory vs. speed)")
  parser.add_argument("--workers", type=int, default=None,
                      help="parallel processes (default: up to 2 CPUs)")
  args = parser.parse_args(argv)
  path = generate.generate_dataset(args.out, args.hours, args.seed,
                                   block_scenes=args.block_scenes,
                                   workers=args.workers)
  print(path)


if __name__ == "__main__":
  main()
