r"""Prints what is in a dataset before training on it.

  python -m experiments.describe_data /path/to/dataset [--json] \
      [--config configs/base.py] [--max_scenes 100]

PATH is a `.zarr` directory or a folder holding exactly one `*.zarr` (the real L5
data or the synthetic world); the map beside it is summarized too. The label
threshold, the sample window and max_scene_frames come from `--config`.
"""

import json
import sys

from absl import app
from absl import flags
from ml_collections import config_flags

from avplan_jax import cli

from avplan_jax.data import datasets
from avplan_jax.data import describe
from avplan_jax.data import l5_zarr
from configs import base

_CONFIG = config_flags.DEFINE_config_file(
    "config", base.__file__, "Config whose data fields the reader uses.")
_JSON = flags.DEFINE_bool("json", False, "Print JSON instead of a table.")
_MAX_SCENES = flags.DEFINE_integer(
    "max_scenes", None, "Look at the first N scenes only.", lower_bound=1)


def main(argv):
  if len(argv) != 2:
    raise app.UsageError("usage: python -m experiments.describe_data PATH "
                         "[--json]")
  config = _CONFIG.value
  source = datasets.open_scene_source(argv[1], config)
  summary = describe.describe_source(
      source, l5_zarr.SceneReadOptions.from_config(config.data),
      max_scenes=_MAX_SCENES.value)
  if _JSON.value:
    json.dump(summary, sys.stdout, indent=1)
    sys.stdout.write("\n")
  else:
    print(describe.format_summary(summary))


if __name__ == "__main__":
  cli.run(main)
