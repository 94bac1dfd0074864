"""Tests of the training loop: data position, logging, config, NaN stop."""

import json
import os
import signal

import jax
import numpy as np
import pytest

from avplan_jax.train import batch_source
from avplan_jax.train import checkpoint
from avplan_jax.train import interruption
from avplan_jax.train import loop
from avplan_jax.train import step_data
from avplan_jax.train import phases
from avplan_jax.train import interval_metrics
from avplan_jax.train import metrics_log
from avplan_jax.train import run_config
from tests import kill_resume
from tests import training_fixtures


class _LabelledSource:
  """Yields (epoch, index) labels instead of batches: checks the data order."""

  def __init__(self, steps_per_epoch, short_epoch=None):
    self.steps_per_epoch = steps_per_epoch
    self._short_epoch = short_epoch

  def __call__(self, epoch):
    count = self.steps_per_epoch - (epoch == self._short_epoch)
    return iter([(epoch, index) for index in range(count)])


def test_step_batches_from_the_start():
  got = list(step_data.step_batches(_LabelledSource(3), 0, 5))
  assert got == [
      (0, (0, 0)),
      (1, (0, 1)),
      (2, (0, 2)),
      (3, (1, 0)),
      (4, (1, 1)),
  ]


def test_step_batches_resume_mid_epoch():
  got = list(step_data.step_batches(_LabelledSource(3), 4, 8))
  assert got == [(4, (1, 1)), (5, (1, 2)), (6, (2, 0)), (7, (2, 1))]


def test_step_batches_reject_a_short_epoch():
  with pytest.raises(ValueError, match="after 2 batches of epoch 1"):
    list(step_data.step_batches(_LabelledSource(3, short_epoch=1), 0, 9))


def test_step_batches_reject_a_padded_training_batch():
  samples = training_fixtures.road_samples(training_fixtures.tiny_config())
  padded = batch_source.in_memory_batches(samples, 6, drop_remainder=False)
  # 16 samples in batches of 6: the third batch holds 4 real samples.
  with pytest.raises(ValueError, match=r"batch 2 of epoch 0 is padded \(2"):
    list(step_data.step_batches(padded, 0, 3))


def test_step_batches_accept_both_kinds_of_source():
  samples = training_fixtures.road_samples(training_fixtures.tiny_config())
  with_method = batch_source.in_memory_batches(samples, 4, shuffle=False)
  callable_source = _LabelledSource(4)
  first = [s for _, s in step_data.step_batches(with_method, 0, 2)]
  np.testing.assert_array_equal(first[1].frame_index, samples.frame_index[4:8])
  assert [s for _, s in step_data.step_batches(callable_source, 0, 2)] == [
      (0, 0),
      (0, 1),
  ]
  with pytest.raises(TypeError, match="is not a batch source"):
    list(
        step_data.step_batches(
            type("NoSource", (), {"steps_per_epoch": 1})(), 0, 1
        )
    )


@pytest.mark.parametrize(
    "steps_per_epoch, epochs, max_steps, expected",
    [(10, 3, -1, 30), (10, 3, 7, 7), (10, 3, 100, 30)],
)
def test_total_steps(steps_per_epoch, epochs, max_steps, expected):
  assert phases.total_steps(steps_per_epoch, epochs, max_steps) == expected


def test_first_non_finite():
  assert interval_metrics.first_non_finite([1.0, 2.0]) is None
  assert interval_metrics.first_non_finite([1.0, np.inf, np.nan]) == 1


def _source(config, samples=None):
  samples = (
      training_fixtures.road_samples(config) if samples is None else samples
  )
  return batch_source.in_memory_batches(
      samples, config.train.batch_size, seed=config.seed
  )


def _event_scalars(folder):
  """{tag: [(step, value), ...]} of the TensorBoard event files in `folder`.

  Reads the TFRecord framing directly (u64 length, u32 crc, data, u32 crc), so
  the test needs neither TensorFlow nor TensorBoard.
  """
  from tensorboardX.proto import event_pb2  # pylint: disable=g-import-not-at-top

  found = {}
  names = sorted(n for n in os.listdir(folder) if "tfevents" in n)
  assert names, f"no event file in {folder}"
  for name in names:
    with open(os.path.join(folder, name), "rb") as f:
      data = f.read()
    offset = 0
    while offset < len(data):
      length = int.from_bytes(data[offset : offset + 8], "little")
      event = event_pb2.Event.FromString(
          data[offset + 12 : offset + 12 + length]
      )
      offset += 12 + length + 4
      for value in event.summary.value:
        found.setdefault(value.tag, []).append((event.step, value.simple_value))
  return found


def test_run_writes_config_metrics_and_checkpoints(tmp_path, capfd):
  config = training_fixtures.tiny_config()  # 2 epochs of 4 steps
  # Evaluation in padded batches (16 samples -> 4 + 4 + 4 + 4 at batch 4 would
  # not pad; take 14 so the last batch holds 2 padding slots).
  eval_source = batch_source.in_memory_batches(
      jax.tree.map(lambda x: x[:14], training_fixtures.road_samples(config)),
      4,
      shuffle=False,
      drop_remainder=False,
  )
  loop.train_and_evaluate(
      config,
      str(tmp_path),
      _source(config),
      eval_batches=eval_source,
      prepare_inputs=training_fixtures.stand_in_prepare_inputs,
  )

  with open(tmp_path / loop.CONFIG_FILE) as f:
    saved = json.load(f)
  assert saved["model"]["name"] == "resnet_tiny"
  assert saved["train"]["batch_size"] == 4

  records = metrics_log.read_records(str(tmp_path / loop.METRICS_FILE))
  train = [r for r in records if r["phase"] == "train"]
  evals = [r for r in records if r["phase"] == "eval"]
  assert [r["step"] for r in train] == [2, 4, 6, 8]  # log_every_steps = 2
  assert [r["epoch"] for r in train] == [0.5, 1.0, 1.5, 2.0]
  assert set(train[0]) == {
      "phase",
      "step",
      "epoch",
      "loss",
      "ade",
      "fde",
      "grad_norm",
      "learning_rate",
      "samples_per_s",
  }
  assert all(r["samples_per_s"] > 0 and r["grad_norm"] > 0 for r in train)
  # Warmup of 2 steps to 3e-3, then cosine over 6: the rate logged at step 4
  # is the one step 4 used, lr(3) = 3e-3 * (1 + cos(pi / 6)) / 2.
  np.testing.assert_allclose(
      train[1]["learning_rate"], 3e-3 * (1 + np.cos(np.pi / 6)) / 2, rtol=1e-5
  )
  assert [r["step"] for r in evals] == [4, 8]  # after every epoch
  assert all(set(r) == {"phase", "step", "epoch", "loss", "ade"} for r in evals)

  # The same records as TensorBoard scalars, beside metrics.jsonl.
  events = _event_scalars(loop.tensorboard_dir(str(tmp_path)))
  assert set(events) == {
      f"train/{n}"
      for n in (
          "loss",
          "ade",
          "fde",
          "grad_norm",
          "learning_rate",
          "samples_per_s",
      )
  } | {"eval/loss", "eval/ade"}
  np.testing.assert_allclose(
      events["train/loss"], [(r["step"], r["loss"]) for r in train], rtol=1e-6
  )
  np.testing.assert_allclose(
      events["eval/ade"], [(r["step"], r["ade"]) for r in evals], rtol=1e-6
  )

  # The bar says "compiling" for the first step (no ETA from a compile) and
  # then times the steps alone; one bar, no cursor moves of nested bars.
  bars = capfd.readouterr().err
  first, *rest = bars.strip("\r\n").split("\r")
  assert first.startswith("train: ") and first.endswith(
      "0/8 [00:00<?, ?step/s, compiling]"
  ), bars
  assert "compiling" not in "".join(rest)
  assert rest[-1].startswith("train: 100%") and "8/8" in rest[-1], bars
  assert "\x1b[A" not in bars

  with checkpoint.Checkpointer(
      loop.checkpoint_dir(str(tmp_path)), 2, keep=2
  ) as checkpointer:
    assert checkpointer.all_steps() == [6, 8]  # keep_checkpoints = 2

  # The finished workdir belongs to its config: an equal one finds it done
  # (an evaluation field may change), another one is refused, naming the
  # field, and the saved config still says what trained the checkpoints.
  with config.unlocked():
    config.eval.closed_loop_scenes = 2
  loop.train_and_evaluate(
      config,
      str(tmp_path),
      _source(config),
      prepare_inputs=training_fixtures.stand_in_prepare_inputs,
  )
  with config.unlocked():
    config.degrade.range_m = 20.0
  with pytest.raises(
      run_config.WorkdirConfigError,
      match=r"another config \(degrade\.range_m: workdir inf, "
      r"this run 20\.0\).*--overwrite",
  ):
    loop.train_and_evaluate(
        config,
        str(tmp_path),
        _source(config),
        prepare_inputs=training_fixtures.stand_in_prepare_inputs,
    )
  assert run_config.load_run_config(str(tmp_path)).degrade.range_m == np.inf
  with checkpoint.Checkpointer(
      loop.checkpoint_dir(str(tmp_path)), 2, keep=2
  ) as checkpointer:
    assert checkpointer.all_steps() == [6, 8]


def test_checkpoints_without_config_are_refused(tmp_path):
  (tmp_path / "checkpoints" / "8").mkdir(parents=True)
  with pytest.raises(
      run_config.WorkdirConfigError,
      match=r"holds checkpoints but .*config.json is missing",
  ):
    run_config.check_workdir(training_fixtures.tiny_config(), str(tmp_path))


def test_finetune_workdir_compares_the_finetune_fields(tmp_path):
  config = training_fixtures.tiny_config()
  run_config.save_config(config, str(tmp_path))
  other = training_fixtures.tiny_config()
  other.finetune.epochs = 7
  run_config.check_workdir(other, str(tmp_path))  # pre-training: not its field
  with pytest.raises(
      run_config.WorkdirConfigError,
      match=r"finetune\.epochs: workdir 2, this run 7",
  ):
    run_config.check_workdir(other, str(tmp_path), finetune=True)


def test_discard_run_removes_only_what_training_wrote(tmp_path):
  for name in ("config.json", "metrics.jsonl", "notes.txt"):
    (tmp_path / name).write_text("x")
  (tmp_path / "checkpoints" / "2").mkdir(parents=True)
  (tmp_path / "tensorboard").mkdir()
  removed = run_config.discard_run(str(tmp_path))
  assert sorted(os.path.basename(p) for p in removed) == [
      "checkpoints",
      "config.json",
      "metrics.jsonl",
      "tensorboard",
  ]
  assert sorted(os.listdir(tmp_path)) == ["notes.txt"]


def test_nan_loss_stops_the_run_naming_the_step(tmp_path):
  config = training_fixtures.tiny_config()  # log and checkpoint every 2 steps
  samples = training_fixtures.road_samples(config)
  broken = np.array(samples.ego_history_xy)
  broken[8:12] = np.nan  # in stored order: batch 2 of epoch 0, i.e. step 3
  source = batch_source.in_memory_batches(
      samples.replace(ego_history_xy=broken),
      config.train.batch_size,
      shuffle=False,
  )
  with pytest.raises(
      FloatingPointError, match=r"loss is nan at step 3 \(epoch 0, batch 2\)"
  ):
    loop.train_and_evaluate(
        config,
        str(tmp_path),
        source,
        prepare_inputs=training_fixtures.stand_in_prepare_inputs,
    )
  # Step 2 was saved; the check ran before step 4's save, so nothing broken was.
  with checkpoint.Checkpointer(
      loop.checkpoint_dir(str(tmp_path)), 2, keep=2
  ) as checkpointer:
    assert checkpointer.all_steps() == [2]


def test_wrong_batch_size_is_reported_before_training(tmp_path):
  config = training_fixtures.tiny_config()
  samples = training_fixtures.road_samples(config)
  source = batch_source.in_memory_batches(samples, 8, seed=0)
  with pytest.raises(
      ValueError, match="batches of 8, expected the per-process " "batch size 4"
  ):
    loop.train_and_evaluate(
        config,
        str(tmp_path),
        source,
        prepare_inputs=training_fixtures.stand_in_prepare_inputs,
    )
  # The config did not make a run: it is not saved as the workdir's.
  assert not (tmp_path / loop.CONFIG_FILE).exists()


class _CtrlCAt:
  """Wraps a batch source and sends this process SIGINT as it yields
  batch `index` of epoch 0, as a Ctrl-C during that step would."""

  def __init__(self, source, index):
    self._source = source
    self._index = index
    self.steps_per_epoch = source.steps_per_epoch

  def __call__(self, epoch):
    batches = batch_source.epoch_batches(self._source, epoch)
    for index, batch in enumerate(batches):
      if epoch == 0 and index == self._index:
        os.kill(os.getpid(), signal.SIGINT)
      yield batch


def test_resume_accepts_other_logging_checkpoints_and_evaluation(
    tmp_path, capsys
):
  config = training_fixtures.tiny_config()  # 8 steps, log and save every 2
  train = lambda config, workdir, source: loop.train_and_evaluate(
      config,
      str(workdir),
      source,
      prepare_inputs=training_fixtures.stand_in_prepare_inputs,
  )
  # Callable sources like the interrupted run's (no saved data position), so
  # the resumed runs reread the epoch as it expects.
  callable_source = lambda: kill_resume.SlowSource(_source(config), 0.0)
  reference = train(config, tmp_path / "reference", _source(config))
  with pytest.raises(interruption.Interrupted) as stopped:
    train(config, tmp_path / "run", _CtrlCAt(_source(config), 2))
  assert stopped.value.step == 3

  # None of these changes the weights of the steps already taken.
  with config.unlocked():
    config.train.log_every_steps = 3
    config.train.checkpoint_every_steps = 5
    config.train.keep_checkpoints = 3
    config.eval.batch_size = 8
    config.eval.closed_loop_scenes = 2
  capsys.readouterr()
  resumed = train(config, tmp_path / "run", callable_source())
  assert "train: resuming from step 3 of 8" in capsys.readouterr().out
  kill_resume.assert_resumed_to_the_reference(resumed, reference, 8)
  records = metrics_log.read_records(str(tmp_path / "run" / loop.METRICS_FILE))
  assert [r["step"] for r in records] == [2, 3, 6, 8]  # the new cadence
  with checkpoint.Checkpointer(
      loop.checkpoint_dir(str(tmp_path / "run")), 5, keep=3
  ) as checkpointer:
    assert checkpointer.all_steps() == [3, 5, 8]
  assert (
      run_config.load_run_config(str(tmp_path / "run")).train.log_every_steps
      == 3
  )

  train(config, tmp_path / "run", callable_source())
  assert "train: training already finished at step 8" in capsys.readouterr().out

  # The learning rate shapes the weights: refused, naming it.
  with config.unlocked():
    config.train.learning_rate = 6e-3
  with pytest.raises(
      run_config.WorkdirConfigError,
      match=r"another config \(train\.learning_rate: workdir 0\.003, "
      r"this run 0\.006\)",
  ):
    train(config, tmp_path / "run", callable_source())
