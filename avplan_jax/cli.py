"""What every command under experiments/ does around its main function.

  from avplan_jax import cli
  ...
  if __name__ == "__main__":
    cli.run(main)

* Library INFO logs (orbax, tfds) drown the progress bars: commands log at
  WARNING unless --verbosity is given (--verbosity=0 shows INFO).
* Compiled programs are kept on disk for later commands (`compilation_cache`;
  AVPLAN_COMPILATION_CACHE=off turns it off; see `run` for commands without JAX).
* A user error (an unknown flag or config key, with the closest existing key; a
  value of the wrong type; a missing or corrupt file; an index out of range; a
  missing checkpoint; a workdir of another config) prints one message naming the
  bad thing on stderr and exits with status 1, without a Python traceback.
  --verbosity=1 shows the traceback as well.
* Training stopped by SIGINT (Ctrl-C) or SIGTERM (SLURM) after saving a
  checkpoint (`avplan_jax.train.interruption.Interrupted`) prints where the
  checkpoint is in one line and exits with 128 + the signal number (130, 143),
  as a shell reports a process ended by that signal.
"""

from __future__ import annotations

import difflib
import logging as std_logging
import os
import sys
from typing import Callable, NoReturn, Sequence

from absl import app
from absl import flags
from absl import logging
import ml_collections
from ml_collections import config_flags

from avplan_jax import compilation_cache
from avplan_jax import config_identity
from avplan_jax.train import interruption

# Exceptions the library raises for bad input, with messages meant for a person.
USER_ERRORS = (
    ValueError,
    KeyError,
    TypeError,
    OSError,
    IndexError,
    FloatingPointError,
)
EXIT_USER_ERROR = 1
CONFIG_FLAG = "config"
TRACEBACK_HINT = "(--verbosity=1 shows the traceback)"


def _program(argv: Sequence[str]) -> str:
  """ "experiments.train" for `python -m experiments.train`."""
  main = sys.modules.get("__main__")
  spec = getattr(main, "__spec__", None)
  if spec is not None and spec.name:
    return spec.name
  return os.path.basename(argv[0]) if argv else "command"


def _verbosity_in(argv: Sequence[str]) -> int | None:
  """The --verbosity / -v value among raw arguments (before flags are parsed)."""
  value = None
  for i, arg in enumerate(argv):
    for name in ("--verbosity", "-v"):
      if arg == name and i + 1 < len(argv):
        value = argv[i + 1]
      elif arg.startswith(name + "="):
        value = arg.split("=", 1)[1]
  try:
    return None if value is None else int(value)
  except ValueError:
    return None


def wants_traceback(argv: Sequence[str] = ()) -> bool:
  """True when --verbosity >= 1 was asked for."""
  if flags.FLAGS.is_parsed():
    return flags.FLAGS["verbosity"].present and flags.FLAGS.verbosity >= 1
  level = _verbosity_in(argv)
  return level is not None and level >= 1


def error_message(error: BaseException) -> str:
  """The text of an exception as a person reads it (KeyError unquoted)."""
  if isinstance(error, KeyError) and len(error.args) == 1:
    text = str(error.args[0])
  else:
    text = str(error)
  return " ".join(text.split()) or type(error).__name__


def fail(argv: Sequence[str], message: str, hint: str = "") -> NoReturn:
  """Prints `PROGRAM: error: message` (and a hint line) and exits 1."""
  print(
      f"{_program(argv)}: error: {message}" + (f"\n{hint}" if hint else ""),
      file=sys.stderr,
  )
  sys.exit(EXIT_USER_ERROR)


def _override_keys(argv: Sequence[str], flag: str) -> list[tuple[str, str]]:
  """(dotted key, argument) of each --FLAG.key=value given."""
  prefix = f"--{flag}."
  return [
      (arg[len(prefix) :].split("=", 1)[0], arg)
      for arg in argv
      if arg.startswith(prefix)
  ]


def _raw_value(argv: Sequence[str], flag: str) -> str | None:
  """The value of --FLAG=V / --FLAG V among raw arguments."""
  for i, arg in enumerate(argv):
    if arg.startswith(f"--{flag}="):
      return arg.split("=", 1)[1]
    if arg == f"--{flag}" and i + 1 < len(argv):
      return argv[i + 1]
  return None


def _loaded_config(argv: Sequence[str], flag: str):
  """The config --FLAG names, loaded apart from the command's flags (whose
  parse failed), or None."""
  defined = flags.FLAGS[flag]
  if isinstance(
      defined.default, ml_collections.ConfigDict
  ):  # a config dict flag
    return defined.default
  path = _raw_value(argv, flag)
  if path is None:
    return None
  alone = flags.FlagValues()
  config_flags.DEFINE_config_file(flag, None, "", flag_values=alone)
  alone_argv = ["config", f"--{flag}={path}"]
  saved_argv = sys.argv
  try:
    sys.argv = alone_argv  # ml_collections reads overrides from sys.argv too
    alone(alone_argv)
    config = alone[flag].value
    return config if isinstance(config, ml_collections.ConfigDict) else None
  except Exception:  # pylint: disable=broad-except
    return None
  finally:
    sys.argv = saved_argv


def unknown_key_message(key: str, known: Sequence[str], where: str) -> str:
  """ "unknown config key 'degrade.rnage_m' in ARG; did you mean 'degrade.range_m'?"."""
  close = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
  if not close:  # a typo in the section: match the leaf among all fields
    leaf = key.rsplit(".", 1)[-1]
    close = [k for k in known if k.rsplit(".", 1)[-1] == leaf][:1]
  return f"unknown config key {key!r} in {where}" + (
      f"; did you mean {close[0]!r}?" if close else ""
  )


# ml_collections re-raises a TypeError or ValueError of a config file's
# get_config as a new one whose text is the formatted traceback, starting so;
# absl then wraps that in its flags error.
_CONFIG_FILE_WRAPPER = "Error whilst parsing config file"


def _config_file_error(error: BaseException) -> BaseException | None:
  """What the config file itself raised (e.g. presets.get's "unknown preset"),
  under ml_collections' and absl's wrappers, or None."""
  while error is not None:
    if str(error).startswith(_CONFIG_FILE_WRAPPER):
      return error.__context__  # raised inside ml_collections' `except`
    error = error.__cause__ or error.__context__
  return None


def _explain_flag_error(
    argv: Sequence[str], error: BaseException, config=None
) -> str:
  """Names the config override behind a parse error (unknown key -> the closest
  existing one), or the config file's own error, else the error's own text.
  `config`: the config the overrides apply to (default: the one --config
  names)."""
  raised = _config_file_error(error)
  if raised is not None:
    path = _raw_value(argv, CONFIG_FLAG)
    return f"--{CONFIG_FLAG}={path}: {error_message(raised)}"
  if config is None and CONFIG_FLAG in flags.FLAGS:
    config = _loaded_config(argv, CONFIG_FLAG)
  if config is not None and hasattr(config, "to_dict"):
    fields = config_identity.flatten(config.to_dict())
    sections = {
        k.rsplit(".", i)[0] for k in fields for i in range(1, k.count(".") + 1)
    }
    for key, arg in _override_keys(argv, CONFIG_FLAG):
      if key not in fields and key not in sections:
        return unknown_key_message(key, sorted(fields), arg)
  return error_message(error)


def define_config_overrides(config: ml_collections.ConfigDict, help_text: str):
  """`config_flags.DEFINE_config_dict(CONFIG_FLAG, config)`: --config.x=y
  overrides of `config`. ml_collections applies them from sys.argv as the flag
  is defined, so a bad one is reported here, like a bad flag."""
  try:
    return config_flags.DEFINE_config_dict(CONFIG_FLAG, config, help_text)
  except Exception as e:  # pylint: disable=broad-except
    if wants_traceback(sys.argv):
      raise
    fail(
        sys.argv,
        _explain_flag_error(sys.argv, e, config),
        "(--help lists every flag with its default)",
    )


def parse_flags(argv: Sequence[str]) -> list[str]:
  """absl's flag parsing, with one-line messages for bad flags and config keys."""
  try:
    remaining = flags.FLAGS(list(argv))
  except Exception as e:  # pylint: disable=broad-except
    # flags.Error for a bad flag or value; ml_collections raises AttributeError
    # or KeyError for an unknown override key.
    if wants_traceback(argv):
      raise
    # --help lists flags, not what a config file accepts: no hint for those.
    in_file = _config_file_error(e) is not None
    fail(
        argv,
        _explain_flag_error(argv, e),
        "" if in_file else "(--help lists every flag with its default)",
    )
  _check_config_loaded(argv)
  return remaining


def _check_config_loaded(argv: Sequence[str]) -> None:
  """A config file that failed to load (ml_collections defers the error to its
  first use) is reported now, naming the file."""
  if CONFIG_FLAG not in flags.FLAGS:
    return
  try:
    flags.FLAGS[CONFIG_FLAG].value.keys()
  except AttributeError:
    return  # not a config flag
  except Exception as e:  # pylint: disable=broad-except
    if wants_traceback(argv):
      raise
    path = _raw_value(argv, CONFIG_FLAG)
    file = (path or "").split(":", 1)[0]
    if file and not os.path.isfile(file):
      fail(
          argv,
          f"--{CONFIG_FLAG}={path}: no such config file {file!r} "
          f"(relative paths start in {os.getcwd()})",
      )
    cause = e.__cause__ or e
    fail(
        argv,
        f"--{CONFIG_FLAG}={path}: cannot load this config file: "
        f"{error_message(cause)}",
    )


class _DropOrbaxRecords(std_logging.Filter):
  """Orbax logs every save at INFO and logs at ERROR what it then raises
  (which the command reports, naming the checkpoint): its records only repeat
  or distract."""

  def filter(self, record: std_logging.LogRecord) -> bool:
    return f"{os.sep}orbax{os.sep}" not in (record.pathname or "")


def quiet_libraries() -> None:
  """WARNING level and no Orbax records unless --verbosity was given."""
  if not flags.FLAGS["verbosity"].present:
    logging.set_verbosity(logging.WARNING)
    std_logging.getLogger("absl").addFilter(_DropOrbaxRecords())


def run(main: Callable[[list[str]], object], compiles: bool = True) -> None:
  """`app.run(main)` with the shared prelude: quiet logs and readable errors.

  `compiles=False` (a command that runs no JAX, such as
  `experiments.make_synthetic`) leaves the compilation cache off, so the
  command starts without importing JAX.
  """

  def guarded(argv):
    quiet_libraries()
    if compiles:
      compilation_cache.enable()
    try:
      return main(argv)
    except interruption.Interrupted as e:
      # Not an error: the run stopped as asked; its traceback says nothing.
      print(e, file=sys.stderr)
      sys.exit(e.exit_code)
    except USER_ERRORS as e:
      if wants_traceback():
        raise
      fail(argv, error_message(e), TRACEBACK_HINT)

  app.run(guarded, flags_parser=parse_flags)
