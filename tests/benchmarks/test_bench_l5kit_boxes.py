"""bench_l5kit_boxes compares like with like: the same frames, the same agents."""

import numpy as np
import pytest

from benchmarks import bench_l5kit_boxes as bench
from configs import base as base_config
from tests import shared_data

pytestmark = pytest.mark.skipif(
    not shared_data.has_l5_sample(), reason=shared_data.ABSENT
)
FRAMES = [10, 60, 200]
# The benchmark's default: the base config's agent slots.
MAX_AGENTS = base_config.get_config().data.max_agents


def _kept_by_l5kit(rows):
  """Rows that pass l5kit's label filter: P(CAR..ANIMAL) > 0.5.

  Written from the dataset's README (labels 3 to 15 of 17), not from our
  reader, which the other side of the comparison goes through.
  """
  probabilities = rows["label_probabilities"]
  return probabilities[:, 3:16].sum(-1) > bench.LABEL_THRESHOLD


def test_both_sides_draw_the_same_agents_of_each_history_frame():
  path = str(shared_data.L5_SAMPLE_ZARR)
  inputs = bench._l5kit_inputs(path, FRAMES)
  samples = bench._our_samples(path, FRAMES, MAX_AGENTS)
  for i, (history, rows, faces) in enumerate(inputs):
    assert len(history) == len(rows) == len(faces) == bench.HISTORY + 1
    # l5kit's history runs newest first.
    assert np.all(np.diff(history["timestamp"]) < 0)
    kept = [int(_kept_by_l5kit(r).sum()) for r in rows]
    # A sample's history, like l5kit's, starts at the current frame.
    ours = np.asarray(samples.agent_valid[i]).sum(0)
    assert kept[0] >= 10  # real traffic is drawn, not an empty street
    np.testing.assert_array_equal(ours, kept)
