"""The published contrasts.txt of each sweep is what its contrast set prints."""

import pathlib

import pytest

from avplan_jax.sweeps import contrasts
from avplan_jax.sweeps import results

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("sweep", sorted(contrasts.SETS))
def test_published_contrasts_are_remade_byte_for_byte(sweep):
  folder = ROOT / "results" / sweep
  lines = contrasts.SETS[sweep](results.read_rows(str(folder)))
  published = (folder / "contrasts.txt").read_text()
  assert "".join(line + "\n" for line in lines) == published
