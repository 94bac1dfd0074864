"""Tests of fine-tuning: it starts from the pre-trained weights, with a fresh
optimizer, at the reduced learning rate, without degradation."""

import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from tests import host_device_env
from avplan_jax.train import batch_source
from avplan_jax.train import checkpoint
from avplan_jax.train import loop
from avplan_jax.train import step as step_lib
from avplan_jax.train import starting_state
from avplan_jax.train import phases
from avplan_jax.train import metrics_log
from tests import training_fixtures

REPO_ROOT = os.path.dirname(
    os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
)


def _config():
  config = training_fixtures.tiny_config()
  config.train.epochs = 1  # pre-training: 16 samples, 4 steps
  config.train.schedule = "warmup_constant"
  config.train.warmup_steps = 0
  config.train.weight_decay = 0.0  # so an Adam step moves a weight by ~lr
  config.finetune.epochs = 1  # fine-tuning: 4 samples, 1 step
  config.finetune.learning_rate_factor = 0.1
  return config


def _pretrained_run(config, workdir, raster_hwc):
  """Writes what a pre-training run leaves: a step-4 checkpoint of weights
  that are not the fine-tuning run's own fresh initialisation (another seed)."""
  phase = phases.Phase("train", 1, config.train.learning_rate, True)
  plan = phases.plan_phase(config, phase, steps_per_epoch=4)
  state = starting_state.initial_state(plan, config.seed + 100, raster_hwc)
  # Non-trivial statistics, so loading them is visible.
  state = state.replace(
      step=4, batch_stats=jax.tree.map(lambda x: x + 0.25, state.batch_stats)
  )
  with checkpoint.Checkpointer(
      loop.checkpoint_dir(workdir), 1, keep=1
  ) as checkpointer:
    checkpointer.save(state, 4)
  return state


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
  """A pre-trained checkpoint and a one-step fine-tuning run from it."""
  config = _config()
  samples = training_fixtures.road_samples(config)
  finetune_batch = jax.tree.map(lambda x: x[:4], samples)
  pretrain_dir = str(tmp_path_factory.mktemp("pretrain"))
  finetune_dir = str(tmp_path_factory.mktemp("finetune"))
  raster_hwc = phases.raster_shape(
      training_fixtures.stand_in_prepare_inputs, finetune_batch
  )
  pretrained = _pretrained_run(config, pretrain_dir, raster_hwc)
  finetuned = loop.finetune(
      config,
      finetune_dir,
      pretrain_dir,
      batch_source.in_memory_batches(finetune_batch, 4, shuffle=False),
      prepare_inputs=training_fixtures.stand_in_prepare_inputs,
  )
  return dict(
      config=config,
      pretrained=pretrained,
      finetuned=finetuned,
      finetune_dir=finetune_dir,
      pretrain_dir=pretrain_dir,
      finetune_batch=finetune_batch,
  )


def test_phases_ask_for_their_rate_epochs_and_degradation(monkeypatch):
  config = _config()
  seen = []
  monkeypatch.setattr(
      loop,
      "run_phase",
      lambda config, workdir, batches, phase, **_: seen.append(phase),
  )
  loop.train_and_evaluate(config, "/unused/train", batches=None)
  loop.finetune(config, "/unused/finetune", "/unused/train", batches=None)
  assert seen == [
      phases.Phase("train", epochs=1, learning_rate=3e-3, degrade=True),
      phases.Phase(
          "finetune", epochs=1, learning_rate=3e-3 * 0.1, degrade=False
      ),
  ]


def test_finetuning_starts_a_fresh_optimizer(runs):
  assert int(runs["pretrained"].step) == 4
  assert int(runs["finetuned"].step) == 1


def test_finetuning_starts_from_the_pretrained_weights_at_the_reduced_rate(
    runs,
):
  # One Adam step from the pre-trained weights moves every weight by
  # lr * g / (|g| + eps) <= lr: at most, and for most weights exactly,
  # lr * factor = 3e-4. Starting anywhere else (a fresh init) would put the
  # weights O(0.1) away; the full rate would move them by 3e-3.
  reduced = 3e-3 * 0.1
  moved = jax.tree.map(
      lambda a, b: np.abs(np.asarray(a) - np.asarray(b)),
      runs["finetuned"].params,
      runs["pretrained"].params,
  )
  largest = max(float(m.max()) for m in jax.tree.leaves(moved))
  np.testing.assert_allclose(largest, reduced, rtol=1e-3)
  head = moved["head"]["kernel"]
  np.testing.assert_allclose(np.median(head), reduced, rtol=1e-3)


def test_finetuning_starts_from_the_pretrained_batch_statistics(runs):
  # The fine-tuning step's forward pass turns the loaded running statistics
  # into momentum * loaded + (1 - momentum) * batch statistics; redo it.
  pretrained, finetuned = runs["pretrained"], runs["finetuned"]
  rasters, _ = jax.jit(
      lambda b: training_fixtures.stand_in_prepare_inputs(
          b, step_lib.step_key(runs["config"].seed, 0), True
      )
  )(runs["finetune_batch"])
  _, updates = jax.jit(
      lambda v, r: pretrained.apply_fn(
          v, r, train=True, mutable=["batch_stats"]
      )
  )(
      {"params": pretrained.params, "batch_stats": pretrained.batch_stats},
      rasters,
  )
  jax.tree.map(
      lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6),
      finetuned.batch_stats,
      updates["batch_stats"],
  )


def test_finetuning_logs_the_reduced_learning_rate(runs):
  records = metrics_log.read_records(
      f"{runs['finetune_dir']}/{loop.METRICS_FILE}"
  )
  assert [(r["phase"], r["step"]) for r in records] == [("finetune", 1)]
  np.testing.assert_allclose(records[0]["learning_rate"], 3e-4, rtol=1e-6)


def test_finished_finetuning_resumes_from_its_own_checkpoint(runs):
  # A second call finds the fine-tuning checkpoint and does not reload the
  # pre-trained weights (nor train further: the phase is complete).
  again = loop.finetune(
      runs["config"],
      runs["finetune_dir"],
      runs["pretrain_dir"],
      batch_source.in_memory_batches(runs["finetune_batch"], 4, shuffle=False),
      prepare_inputs=training_fixtures.stand_in_prepare_inputs,
  )
  assert int(again.step) == 1
  jax.tree.map(
      np.testing.assert_array_equal, again.params, runs["finetuned"].params
  )


@pytest.mark.parametrize("init", ["workdir", "checkpoints"])
def test_finetuning_into_the_pretraining_workdir_is_refused(runs, init):
  # Else the pre-training checkpoints would be taken for fine-tuning ones.
  pretrain_dir = runs["pretrain_dir"]
  init_dir = (
      pretrain_dir if init == "workdir" else loop.checkpoint_dir(pretrain_dir)
  )
  with pytest.raises(ValueError, match="fine-tune into a different workdir"):
    loop.finetune(
        runs["config"],
        pretrain_dir,
        init_dir,
        batch_source.in_memory_batches(runs["finetune_batch"], 4),
        prepare_inputs=training_fixtures.stand_in_prepare_inputs,
    )


# Pre-trains and fine-tunes on a mesh of two host devices (the CPU default,
# `train.host_devices`), in a process that has them.
_FINETUNE_ON_TWO_DEVICES = """
import sys
import jax
from avplan_jax.train import batch_source, loop, phases
from tests import training_fixtures
from tests.train.test_finetune import _config, _pretrained_run
assert len(jax.devices()) == 2
config = _config()
config.train.host_devices = 2
samples = training_fixtures.road_samples(config)
batch = jax.tree.map(lambda x: x[:4], samples)
raster_hwc = phases.raster_shape(training_fixtures.stand_in_prepare_inputs, batch)
_pretrained_run(config, sys.argv[1], raster_hwc)
state = loop.finetune(
    config,
    sys.argv[2],
    sys.argv[1],
    batch_source.in_memory_batches(batch, 4, shuffle=False),
    prepare_inputs=training_fixtures.stand_in_prepare_inputs,
)
assert int(state.step) == 1
print(sorted(d.id for d in state.params["head"]["kernel"].devices()))
"""


def test_finetuning_on_two_host_devices_starts_from_the_base(tmp_path):
  # The study's first fine-tuned 10x cell stopped here (2026-12-25): the
  # restored weights sat on one device and jit asked for both ("Received
  # incompatible devices for jitted computation").
  env = host_device_env.with_host_devices(2)
  done = subprocess.run(
      [
          sys.executable,
          "-c",
          _FINETUNE_ON_TWO_DEVICES,
          str(tmp_path / "pretrain"),
          str(tmp_path / "finetune"),
      ],
      cwd=REPO_ROOT,
      env=env,
      capture_output=True,
      text=True,
      timeout=300,
      check=False,
  )
  assert done.returncode == 0, done.stderr[-3000:]
  assert done.stdout.strip().splitlines()[-1] == "[0, 1]"
