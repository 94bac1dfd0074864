"""The benchmarks' interleaved timing calls its functions in turn."""

import numpy as np

from benchmarks import timing


def test_interleaved_calls_alternate_after_one_warm_up_each():
  calls = []

  def recorder(name):
    def fn(value):
      calls.append((name, value))
      return np.float32(value)

    return fn

  spans = timing.interleaved_wall_and_cpu(
      {"a": recorder("a"), "b": recorder("b")}, [(1,), (2,), (3,)]
  )
  assert calls == [
      ("a", 1), ("b", 1),  # warm-ups
      ("a", 1), ("b", 1), ("a", 2), ("b", 2), ("a", 3), ("b", 3),
  ]  # fmt: skip
  assert set(spans) == {"a", "b"}
  for runs in spans.values():
    assert runs.shape == (3, 2)
    assert np.all(runs >= 0)
