"""Exact checks of the pedestrians' turn draws, made once per batch."""

import numpy as np

from avplan_jax.synthetic import counter_random
from avplan_jax.synthetic.traffic import pedestrians

_STREAM = pedestrians.STREAM_TURN


def test_turn_draws_are_the_counter_random_values():
  keys = np.array([9, -4], np.int64)
  turns = pedestrians.turn_draws(keys, 3)  # 2 scenes x 3 slots
  assert turns.shape == (6, pedestrians.TABLED_TURNS)
  # Row s * 3 + p is slot p of scene s.
  assert turns[4, 7] == counter_random.uniform(-4, 1, 7, _STREAM)
  assert turns[2, 0] == counter_random.uniform(9, 2, 0, _STREAM)


def test_turn_uniforms_from_the_table_and_beyond_it():
  keys = np.array([9, -4], np.int64)
  turns = pedestrians.turn_draws(keys, 3)
  idx = np.array([4, 2, 5])
  choices = np.array([7, pedestrians.TABLED_TURNS + 2, 0])
  expected = [
      counter_random.uniform(-4, 1, 7, _STREAM),
      counter_random.uniform(9, 2, pedestrians.TABLED_TURNS + 2, _STREAM),
      counter_random.uniform(-4, 2, 0, _STREAM),
  ]
  got = pedestrians.turn_uniforms(turns, keys, idx, 3, choices)
  np.testing.assert_array_equal(got, expected)
  # Without a table every turn is hashed, to the same values.
  np.testing.assert_array_equal(
      pedestrians.turn_uniforms(None, keys, idx, 3, choices), expected
  )
