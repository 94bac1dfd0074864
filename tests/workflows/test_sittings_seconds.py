"""A run's training seconds add up over the sittings that trained it."""

import json

import pytest

from avplan_jax.workflows import sweep_runner


def _clock(monkeypatch, times):
  """time.time() in sweep_runner returns `times` in turn."""
  ticks = iter(times)
  monkeypatch.setattr(sweep_runner.time, "time", lambda: next(ticks))


def test_an_interrupted_sitting_keeps_its_seconds_for_the_next(
    tmp_path, monkeypatch
):
  def interrupted():
    raise KeyboardInterrupt

  # First sitting: 100 s, then an interrupt; the total is still written.
  _clock(monkeypatch, [1000.0, 1100.0])
  with pytest.raises(KeyboardInterrupt):
    sweep_runner._timed_over_sittings(str(tmp_path), interrupted)
  record = json.loads((tmp_path / sweep_runner.SITTINGS_FILE).read_text())
  assert record["seconds"] == 100.0

  # Second sitting: 30 s more; the row gets both sittings' seconds.
  _clock(monkeypatch, [5000.0, 5030.0, 5030.0])
  total = sweep_runner._timed_over_sittings(str(tmp_path), lambda: None)
  assert total == 130.0
  record = json.loads((tmp_path / sweep_runner.SITTINGS_FILE).read_text())
  assert record["seconds"] == 130.0


def test_a_folder_without_the_record_counts_this_sitting_only(
    tmp_path, monkeypatch
):
  _clock(monkeypatch, [10.0, 12.5, 12.5])
  assert sweep_runner._timed_over_sittings(str(tmp_path), lambda: None) == 2.5


def test_a_damaged_record_is_named(tmp_path):
  (tmp_path / sweep_runner.SITTINGS_FILE).write_text("{not json")
  with pytest.raises(ValueError, match="train_seconds.json: not a training"):
    sweep_runner._timed_over_sittings(str(tmp_path), lambda: None)
