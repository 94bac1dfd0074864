r"""Prints what is in a dataset before training on it.

  python -m experiments.describe_data /path/to/dataset [--json] \
      [--config configs/base.py] [--max_scenes 100]
  python -m experiments.describe_data SYNTH --compare REAL.zarr \
      [--figure describe_compare.png]

PATH is a `.zarr` directory or a folder holding exactly one `*.zarr` (the real L5
data or the synthetic world); the map beside it is summarized too. The label
threshold, the sample window and max_scene_frames come from `--config`.

With --compare, both datasets' statistics are printed in one table (one column
each) and a figure of their distributions (kept agents' distance and bearing,
ego speed) is written to --figure.
"""

import json
import os
import sys

from absl import app
from absl import flags
from ml_collections import config_flags

from avplan_jax import cli
from avplan_jax.data import datasets
from avplan_jax.data import describe
from avplan_jax.data import l5_zarr
from avplan_jax.plots import dataset_plots
from configs import base

_CONFIG = config_flags.DEFINE_config_file(
    "config", base.__file__, "Config whose data fields the reader uses."
)
_JSON = flags.DEFINE_bool("json", False, "Print JSON instead of a table.")
_MAX_SCENES = flags.DEFINE_integer(
    "max_scenes", None, "Look at the first N scenes only.", lower_bound=1
)
_COMPARE = flags.DEFINE_string(
    "compare", None, "A second dataset (e.g. real L5 data) to put side by side."
)
_FIGURE = flags.DEFINE_string(
    "figure",
    "describe_compare.png",
    "With --compare: PNG of both datasets' distributions.",
)


def main(argv):
  if len(argv) != 2:
    raise app.UsageError(
        "usage: python -m experiments.describe_data PATH "
        "[--compare OTHER_PATH] [--json]"
    )
  config = _CONFIG.value
  options = l5_zarr.SceneReadOptions.from_config(config.data)
  paths = [argv[1]] + ([_COMPARE.value] if _COMPARE.value else [])
  summaries = {}
  for path in paths:
    summaries[path] = describe.describe_source(
        datasets.open_scene_source(path, config),
        options,
        max_scenes=_MAX_SCENES.value,
    )
  if _COMPARE.value is None:
    (summary,) = summaries.values()
    if _JSON.value:
      json.dump(summary, sys.stdout, indent=1)
      sys.stdout.write("\n")
    else:
      print(describe.format_summary(summary))
    return
  # Columns are named A, B (paths are listed above the table).
  named = dict(zip("AB", summaries.values()))
  figure = dataset_plots.plot_distributions(
      {
          f"{name}: {_short(path)}": summary
          for (name, summary), path in zip(named.items(), paths)
      },
      _FIGURE.value,
  )
  if _JSON.value:
    json.dump({"datasets": named, "figure": figure}, sys.stdout, indent=1)
    sys.stdout.write("\n")
  else:
    print(describe.format_comparison(named))
    print(f"figure: {figure}")


def _short(path: str) -> str:
  """The last folder or file name of a path (figure legends)."""
  return os.path.basename(os.path.normpath(path))


if __name__ == "__main__":
  cli.run(main)
