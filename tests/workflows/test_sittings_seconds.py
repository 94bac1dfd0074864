"""A run's training seconds add up over the sittings that trained it."""

import json
import time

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


def _seconds_on_disk(folder) -> float | None:
  path = folder / sweep_runner.SITTINGS_FILE
  return json.loads(path.read_text())["seconds"] if path.exists() else None


def test_a_phase_in_progress_keeps_its_count_on_disk(tmp_path):
  # A sitting killed outright (SIGKILL) runs no `finally`: what the next
  # sitting adds to is what the heartbeat wrote while the phase ran.
  seen_while_running = []

  def work():
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline:
      seconds = _seconds_on_disk(tmp_path)
      if seconds is not None and seconds >= 0.05:
        seen_while_running.append(seconds)
        return
      time.sleep(0.01)

  total = sweep_runner._timed_over_sittings(
      str(tmp_path), work, heartbeat_s=0.02
  )
  assert seen_while_running, "no count was written while the phase ran"
  assert total >= seen_while_running[0]
  assert _seconds_on_disk(tmp_path) == total


def test_the_heartbeat_waits_for_the_phase_folder(tmp_path):
  folder = tmp_path / "train_x"  # made by training, not before it

  def work():
    time.sleep(0.1)  # heartbeats pass while the folder does not exist
    folder.mkdir()

  total = sweep_runner._timed_over_sittings(str(folder), work, heartbeat_s=0.01)
  assert _seconds_on_disk(folder) == total
  assert not list(tmp_path.glob("*.tmp.*"))
