"""The persistent XLA compilation cache every command under experiments/ uses.

JAX's persistent cache keeps each compiled program on disk, keyed by the
program, the JAX and XLA versions and the device, so a later process loads it
instead of compiling (a cached program is the same executable: results do not
change). Programs that take their arrays as inputs hit it in every later run
of the same shapes: a sweep's training steps, the closed loop's start of a
queue. The evaluation's model programs embed the weights as constants
(`policies.make_model_policy`), so they hit only when the same checkpoint is
evaluated again (issue 32: compiling was 40-60 % of one study cell's
evaluation).

Where: `$JAX_COMPILATION_CACHE_DIR` if set (JAX's own variable), else
`$AVPLAN_COMPILATION_CACHE`, else `~/.cache/avplan_jax/xla`;
`AVPLAN_COMPILATION_CACHE=off` turns it off.
"""

from __future__ import annotations

import os

ENVIRONMENT_VARIABLE = "AVPLAN_COMPILATION_CACHE"
OFF = "off"
DEFAULT_FOLDER = os.path.join("~", ".cache", "avplan_jax", "xla")
# Least recently used entries go beyond it: each evaluation adds its model
# programs (~2 MB at the study preset), which only that checkpoint reuses.
MAX_BYTES = 2 * 1024**3


def folder(environ=None) -> str | None:
  """The cache folder the environment asks for (None: off)."""
  environ = os.environ if environ is None else environ
  if environ.get("JAX_COMPILATION_CACHE_DIR"):
    return environ["JAX_COMPILATION_CACHE_DIR"]
  chosen = environ.get(ENVIRONMENT_VARIABLE, DEFAULT_FOLDER)
  if chosen.strip().lower() in (OFF, ""):
    return None
  return os.path.expanduser(chosen)


def enable(environ=None) -> str | None:
  """Turns the persistent cache on at `folder(environ)`; returns the folder.

  Call before the first compilation (`cli.run` does). Programs that compile
  in under a second are not kept (JAX's default threshold); the folder is
  kept under `MAX_BYTES`. A cache JAX's own variable names (the tests')
  keeps JAX's settings as they are.
  """
  environ = os.environ if environ is None else environ
  where = folder(environ)
  if where is None:
    return None
  # Imported here, not at the top: `cli` imports this module for every
  # command, and commands that compile nothing start without JAX.
  import jax  # pylint: disable=g-import-not-at-top

  jax.config.update("jax_compilation_cache_dir", where)
  if not environ.get("JAX_COMPILATION_CACHE_DIR"):
    jax.config.update("jax_compilation_cache_max_size", MAX_BYTES)
  return where
