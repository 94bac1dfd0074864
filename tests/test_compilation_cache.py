"""Where the commands' persistent XLA compilation cache lives."""

import os

from avplan_jax import compilation_cache


def test_the_cache_folder_follows_the_environment():
  home = os.path.expanduser(compilation_cache.DEFAULT_FOLDER)
  assert compilation_cache.folder({}) == home
  assert compilation_cache.folder({"AVPLAN_COMPILATION_CACHE": "/c"}) == "/c"
  assert compilation_cache.folder({"AVPLAN_COMPILATION_CACHE": "off"}) is None
  assert compilation_cache.folder({"AVPLAN_COMPILATION_CACHE": ""}) is None
  # JAX's own variable wins: it is what JAX itself would read.
  both = {"JAX_COMPILATION_CACHE_DIR": "/j", "AVPLAN_COMPILATION_CACHE": "off"}
  assert compilation_cache.folder(both) == "/j"
