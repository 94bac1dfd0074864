"""Training stopped by SIGINT or SIGTERM: a checkpoint, one line, a clean resume.

Run as a module (`python -m tests.train.test_interruption WORKDIR SOURCE`) this
file is the worker that the tests interrupt: it trains slowly through
`cli.run`, as the commands under experiments/ do.
"""

import os
import pickle
import re
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from avplan_jax import cli
from avplan_jax.data import loader
from avplan_jax.train import batch_source
from avplan_jax.train import interruption
from avplan_jax.train import loop
from avplan_jax.train import metrics_log
from tests import kill_resume
from tests import training_fixtures

STEPS = 8  # 2 epochs of 4 steps
_LINE = re.compile(
    r"interrupted at step (\d+), checkpoint saved in (.+); "
    r"rerun the same command to resume"
)
_FIRST_LOG_S = 120  # the worker's first logged step comes within this


# --- The handler and the exception. -------------------------------------------


def test_exit_codes_message_and_pickling():
  stopped = interruption.Interrupted(signal.SIGINT, 5, "/runs/a")
  assert (stopped.signal_number, stopped.step, stopped.workdir) == (
      2,
      5,
      "/runs/a",
  )
  assert stopped.exit_code == 130
  assert interruption.Interrupted(signal.SIGTERM, 5, "/runs/a").exit_code == 143
  assert str(stopped) == (
      "interrupted at step 5, checkpoint saved in /runs/a; "
      "rerun the same command to resume"
  )
  copy = pickle.loads(pickle.dumps(stopped))
  assert (copy.signal_number, copy.step, copy.workdir) == (2, 5, "/runs/a")


def _simulated_save(seconds=0.3):
  """Busy Python work, interruptible between any two bytecodes."""
  deadline = time.monotonic() + seconds
  written = 0
  while time.monotonic() < deadline:
    written += 1
  return written


def test_a_second_signal_during_the_save_does_not_raise():
  before = {s: signal.getsignal(s) for s in interruption.STOP_SIGNALS}
  with interruption.catch_stop_signals() as stop:
    assert not stop.requested
    os.kill(os.getpid(), signal.SIGTERM)
    _simulated_save(0.05)
    assert stop.signal_number == signal.SIGTERM
    # The loop saves now; a Ctrl-C meanwhile must not raise KeyboardInterrupt.
    timer = threading.Timer(0.1, os.kill, (os.getpid(), signal.SIGINT))
    timer.start()
    assert _simulated_save(0.3) > 0
    timer.join()
    assert stop.signal_number == signal.SIGTERM  # the first one is kept
  assert {s: signal.getsignal(s) for s in interruption.STOP_SIGNALS} == before


def test_handlers_come_back_when_the_block_raises():
  before = signal.getsignal(signal.SIGINT)
  with pytest.raises(RuntimeError):
    with interruption.catch_stop_signals():
      raise RuntimeError("boom")
  assert signal.getsignal(signal.SIGINT) is before
  with pytest.raises(KeyboardInterrupt):  # Python's own handler again
    os.kill(os.getpid(), signal.SIGINT)
    _simulated_save(1.0)


def test_an_ignored_signal_stays_ignored():
  before = signal.signal(signal.SIGTERM, signal.SIG_IGN)
  try:
    with interruption.catch_stop_signals() as stop:
      assert signal.getsignal(signal.SIGTERM) is signal.SIG_IGN
      os.kill(os.getpid(), signal.SIGTERM)
      _simulated_save(0.05)
      assert not stop.requested
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_IGN
  finally:
    signal.signal(signal.SIGTERM, before)


def test_outside_the_main_thread_nothing_is_installed():
  before = signal.getsignal(signal.SIGINT)
  seen = {}

  def body():
    with interruption.catch_stop_signals() as stop:
      seen["handler"] = signal.getsignal(signal.SIGINT)
      seen["requested"] = stop.requested

  thread = threading.Thread(target=body)
  thread.start()
  thread.join()
  assert seen == {"handler": before, "requested": False}


def test_a_resumed_writer_drops_the_records_past_its_step(tmp_path):
  path = str(tmp_path / "metrics.jsonl")
  events = str(tmp_path / "tensorboard")
  with metrics_log.MetricsWriter(path, tensorboard_dir=events) as writer:
    for step in (1, 2, 3, 4):
      writer.write({"phase": "train", "step": step, "loss": 1.0 / step})
    writer.write({"phase": "eval", "step": 4, "loss": 0.5})
  with open(path, "a") as f:
    f.write('{"phase": "train", "st')  # the half line of a killed run
  with metrics_log.MetricsWriter(
      path, tensorboard_dir=events, start_step=2
  ) as writer:
    writer.write({"phase": "train", "step": 3, "loss": 0.0})
  assert [
      (r["phase"], r["step"], r["loss"]) for r in metrics_log.read_records(path)
  ] == [("train", 1, 1.0), ("train", 2, 0.5), ("train", 3, 0.0)]
  assert _visible_steps(events, "train/loss") == [1, 2, 3]


def _events(folder):
  """The events of the TensorBoard files in `folder`, in the order written."""
  from tensorboardX.proto import event_pb2  # pylint: disable=g-import-not-at-top

  found = []
  for name in sorted(n for n in os.listdir(folder) if "tfevents" in n):
    with open(os.path.join(folder, name), "rb") as f:
      data = f.read()
    offset = 0
    while offset < len(data):
      length = int.from_bytes(data[offset : offset + 8], "little")
      found.append(
          event_pb2.Event.FromString(data[offset + 12 : offset + 12 + length])
      )
      offset += 12 + length + 4
  return found


def _visible_steps(folder, tag):
  """Steps of `tag` as TensorBoard shows them: a session START at step s
  hides the events of steps >= s written before it (its purge)."""
  steps = []
  for event in _events(folder):
    if event.session_log.status == event.session_log.START:
      steps = [s for s in steps if s < event.step]
    steps += [event.step for v in event.summary.value if v.tag == tag]
  return steps


# --- A training run interrupted in a subprocess. ------------------------------


def _config():
  config = kill_resume.resume_config()  # logs every step
  # No periodic checkpoint before the end: the interruption has to save.
  config.train.checkpoint_every_steps = 100
  return config


def _batches(config, source, seconds):
  """The loader's phase iterator ("grain"), or a callable source without one
  ("callable": a resumed run reads and discards the epoch's earlier batches)."""
  samples = training_fixtures.road_samples(config)  # 16 samples: 4 steps/epoch
  if source == "grain":
    records = kill_resume.SlowRecords(samples, seconds)
    return loader.train_loader(
        records, config, process_index=0, process_count=1, prefetch=0
    )
  batches = batch_source.in_memory_batches(
      samples, config.train.batch_size, seed=config.seed
  )
  return kill_resume.SlowSource(batches, seconds)


def _train(workdir, source, seconds=0.0):
  config = _config()
  return loop.train_and_evaluate(
      config,
      workdir,
      _batches(config, source, seconds),
      prepare_inputs=training_fixtures.stand_in_prepare_inputs,
  )


def _train_records(workdir):
  path = os.path.join(workdir, loop.METRICS_FILE)
  if not os.path.exists(path):
    return []
  return [r for r in metrics_log.read_records(path) if r["phase"] == "train"]


def _signal_after_first_log(worker, workdir, signal_number, outcome):
  """Sends `signal_number` to `worker` once it has logged a step (a thread)."""
  deadline = time.monotonic() + _FIRST_LOG_S
  while not _train_records(workdir):
    if worker.poll() is not None or time.monotonic() > deadline:
      outcome["error"] = "the worker logged no step"
      return
    time.sleep(0.02)
  worker.send_signal(signal_number)
  outcome["logged"] = [r["step"] for r in _train_records(workdir)]


def _interrupt_worker(workdir, source, signal_number, train_reference):
  """Runs the worker into `workdir`, signalled after its first logged step,
  while `train_reference()` runs here; returns (its result, (rc, stderr))."""
  worker = subprocess.Popen(
      [sys.executable, "-m", "tests.train.test_interruption", workdir, source],
      cwd=kill_resume.REPO_ROOT,
      stdout=subprocess.DEVNULL,
      stderr=subprocess.PIPE,
      text=True,
  )
  outcome = {}
  sender = threading.Thread(
      target=_signal_after_first_log,
      args=(worker, workdir, signal_number, outcome),
  )
  sender.start()
  try:
    reference = train_reference()
    sender.join(timeout=_FIRST_LOG_S + 30)
    _, stderr = worker.communicate(timeout=120)
  finally:
    if worker.poll() is None:
      worker.kill()
      worker.wait()
  assert "error" not in outcome, (outcome, stderr)
  return reference, (worker.returncode, stderr)


@pytest.mark.parametrize(
    "signal_number, source",
    [(signal.SIGINT, "callable"), (signal.SIGTERM, "grain")],
    ids=["sigint-callable", "sigterm-grain"],
)
def test_interrupted_run_saves_says_so_and_resumes_to_the_same_run(
    tmp_path, capsys, signal_number, source
):
  stopped_dir = str(tmp_path / "stopped")
  reference_dir = str(tmp_path / "uninterrupted")
  reference, (returncode, stderr) = _interrupt_worker(
      stopped_dir, source, signal_number, lambda: _train(reference_dir, source)
  )

  # Exit status 128 + N, one line at the end of stderr, no traceback.
  assert returncode == 128 + signal_number, stderr
  assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr
  last = re.split(r"[\r\n]+", stderr.strip())[-1]
  matched = _LINE.fullmatch(last)
  assert matched, stderr
  step = int(matched.group(1))
  assert matched.group(2) == os.path.abspath(stopped_dir)
  assert 1 < step < STEPS  # the step after the first log, mid-epoch or later

  # The checkpoint of that step, with its data position, and its metrics.
  assert kill_resume.finalised_steps(stopped_dir) == [step]
  if source == "grain":
    data_dir = os.path.join(loop.checkpoint_dir(stopped_dir), str(step), "data")
    assert os.listdir(data_dir)
  assert [r["step"] for r in _train_records(stopped_dir)] == list(
      range(1, step + 1)
  )

  capsys.readouterr()
  resumed = _train(stopped_dir, source)
  assert (
      f"train: resuming from step {step} of {STEPS}" in capsys.readouterr().out
  )
  kill_resume.assert_resumed_to_the_reference(resumed, reference, STEPS)
  records = _train_records(stopped_dir)
  assert [r["step"] for r in records] == list(range(1, STEPS + 1))
  np.testing.assert_allclose(
      [r["loss"] for r in records],
      [r["loss"] for r in _train_records(reference_dir)],
      rtol=1e-6,
  )
  assert _visible_steps(loop.tensorboard_dir(stopped_dir), "train/loss") == (
      list(range(1, STEPS + 1))
  )

  _train(stopped_dir, source)
  assert (
      f"train: training already finished at step {STEPS}"
      in capsys.readouterr().out
  )


def _worker(argv):
  _train(argv[1], argv[2], seconds=0.5)  # absl exits with what main returns


if __name__ == "__main__":
  cli.run(_worker)
