"""One persistent compilation cache for the test runs.

Many tests compile the same programs (a tiny model's train step, the same
pipeline at the same shapes) in separate modules, pytest-xdist workers and
subprocesses (the kill-resume runs, the notebooks). JAX's persistent
compilation cache, in one folder set before any worker starts and inherited
through the environment, compiles each program once: measured on 7 of the
heaviest test files (-n 2, same loaded machine), 647 s with an empty cache
against 694 s without one, and 142 s against 495 s when the folder is warm
from an earlier run. A cache entry is keyed by the program, the compiler
options and the jax version, and holds what the compiler made, so results are
the same bit for bit.

The folder is `CACHE_DIR` (kept between runs, at most `MAX_BYTES`), unless
JAX_COMPILATION_CACHE_DIR names another; JAX_ENABLE_COMPILATION_CACHE=false
turns the cache off.
"""

import os

import pytest

CACHE_DIR = os.path.join(
    os.path.expanduser("~"), ".cache", "avplan_jax", "test_compile_cache"
)
MAX_BYTES = str(2 * 1024**3)  # least recently used entries go beyond it
MIN_COMPILE_SECONDS = "0.5"  # tests compile many programs of 0.5-1 s


def pytest_configure(config):
  """Sets the cache's environment for this process and the workers it starts
  (jax reads it when first imported, which happens after this hook)."""
  if hasattr(config, "workerinput"):  # an xdist worker: inherited already
    return
  os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", CACHE_DIR)
  os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", MAX_BYTES)
  os.environ.setdefault(
      "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", MIN_COMPILE_SECONDS
  )


def pytest_collection_modifyitems(config, items):
  """Puts the tests of a module that share a module-scoped fixture in one
  pytest-xdist group (`--dist loadgroup`, pytest.ini), so that one worker
  runs them and the fixture (a trained run, an executed notebook) is built
  once, not once on each worker that draws one of its tests."""
  del config  # unused
  for item in items:
    info = getattr(item, "_fixtureinfo", None)
    fixture_defs = info.name2fixturedefs.values() if info else ()
    if any(d.scope == "module" for defs in fixture_defs for d in defs):
      item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::")[0]))
