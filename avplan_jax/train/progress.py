"""What a training phase shows a person while it runs: one progress bar, and
one line when a rerun finds a checkpoint (resuming, or already finished).

Only process 0 shows anything, so a multi-process run prints each line once.
"""

from __future__ import annotations

import jax
import tqdm


class StepBar:
  """The phase's progress bar; it says "compiling" until the first step is done.

  The first step compiles the train step (seconds to minutes), so an ETA from
  its time is wrong by orders of magnitude. A bar marked "compiling" stands for
  it (and is erased); the real bar starts after it, timing steps only.
  """

  def __init__(self, total: int, initial: int, name: str, disable: bool):
    self._args = dict(total=total, desc=name, disable=disable, unit="step")
    self._compiling = initial < total  # a finished phase compiles nothing
    self._bar = tqdm.tqdm(
        initial=initial,
        leave=not self._compiling,
        postfix="compiling" if self._compiling else None,
        **self._args,
    )

  def update(self):
    """One more step done."""
    if self._compiling:
      done = self._bar.n + 1
      self._bar.close()
      self._bar = tqdm.tqdm(initial=done, **self._args)
      self._compiling = False
    else:
      self._bar.update(1)

  def set_postfix(self, **values):
    self._bar.set_postfix(**values)

  def close(self):
    self._bar.close()

  def __enter__(self):
    return self

  def __exit__(self, *exc):
    self.close()


def announce_start(phase_name: str, start: int, num_steps: int, resumed: bool):
  """One line on stdout when a rerun finds a checkpoint: resuming or done."""
  if not resumed or jax.process_index() != 0:
    return
  if start >= num_steps:
    tqdm.tqdm.write(f"{phase_name}: training already finished at step {start}")
  else:
    tqdm.tqdm.write(f"{phase_name}: resuming from step {start} of {num_steps}")
