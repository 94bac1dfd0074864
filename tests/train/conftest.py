"""Ctrl-C as a terminal delivers it, for the interruption tests.

A suite started in the background by a script (`bash .ci/run &`, a CI agent's
job) inherits SIGINT ignored: POSIX shells ignore it for asynchronous commands,
and Python then leaves it so. `train.interruption` rightly keeps an ignored
signal ignored, so the tests that send SIGINT to a training run (here and in
the subprocesses they start, which inherit the disposition) would see nothing
happen. They get Python's own handler back for their duration.
"""

import signal

import pytest


@pytest.fixture(autouse=True)
def python_handles_sigint():
  """Python's default SIGINT handler during each test, if it was ignored."""
  before = signal.getsignal(signal.SIGINT)
  if before is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
  yield
  signal.signal(signal.SIGINT, before)
