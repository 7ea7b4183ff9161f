"""Keeping Brax's and MuJoCo's noise out of a run's output and out of the working directory.

- `import_brax_envs()` imports `brax.envs` without the two lines MJX prints to stdout when the
  optional `warp` package is absent ("Failed to import warp: ..." / "Failed to import
  mujoco_warp: ..."; MJX-Warp is never used here) and without JAXopt's import-time
  "no longer maintained" DeprecationWarning. Anything else printed or warned passes through.
- `quiet_brax()` drops Brax's "not actively being maintained" UserWarning, which Brax repeats
  on every model load, and the "Accessing `ncon` directly from `Data` is deprecated" warning
  that Brax's contact code triggers in MJX each time a step is traced.
- `no_mujoco_log_file()` stops MuJoCo appending its warnings to `MUJOCO_LOG.TXT` in the
  current directory; the warnings still print to the console.
- `mujoco_compiler_warnings_once(key)` lets MuJoCo's console warnings through while the first
  env of `key` is built in the process and holds them back while later ones are (the same model
  compiles with the same warnings, e.g. Gymnasium's HalfCheetah `settotalmass` deprecation, which
  an evaluation of 10 parallel episodes per seed would otherwise print 10 times per seed).
"""

from __future__ import annotations

import contextlib
import functools
import io
import re
import sys
import warnings
from collections.abc import Iterator
from typing import Any

_WARP_IMPORT_LINE = re.compile(r"^Failed to import (?:warp|mujoco_warp): ")
_JAXOPT_DEPRECATION = r"JAXopt is no longer maintained"
_BRAX_UNMAINTAINED = r"Brax System, piplines and environments are not actively being maintained"
_MJX_NCON_DEPRECATION = r"Accessing `ncon` directly from `Data` is deprecated"
_MUJOCO_DEFAULT_LOG = "MUJOCO_LOG.TXT"
_BUILT_ONCE: set[str] = set()  # keys of mujoco_compiler_warnings_once whose first build printed its warnings


@contextlib.contextmanager
def _drop_stdout_lines(pattern: re.Pattern[str]) -> Iterator[None]:
    """Captures stdout for the block, then writes back every line that `pattern` does not match."""
    buf = io.StringIO()
    try:
        with contextlib.redirect_stdout(buf):
            yield
    finally:
        kept = [line for line in buf.getvalue().splitlines(keepends=True) if not pattern.match(line)]
        if kept:
            sys.stdout.write("".join(kept))
            sys.stdout.flush()


@functools.cache
def import_brax_envs() -> Any:
    """`brax.envs`, imported without MJX's warp-import lines and JAXopt's deprecation warning;
    also calls `no_mujoco_log_file()`."""
    with _drop_stdout_lines(_WARP_IMPORT_LINE), warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=_JAXOPT_DEPRECATION, category=DeprecationWarning)
        from brax import envs
    no_mujoco_log_file()
    return envs


@contextlib.contextmanager
def quiet_brax() -> Iterator[None]:
    """Ignores Brax's "not actively being maintained" UserWarning (every model load) and MJX's
    `ncon` DeprecationWarning (every trace of Brax's contact code); nothing else."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=_BRAX_UNMAINTAINED, category=UserWarning)
        warnings.filterwarnings("ignore", message=_MJX_NCON_DEPRECATION, category=DeprecationWarning)
        yield


def _warn(message: str) -> None:
    warnings.warn(f"MuJoCo: {message}", RuntimeWarning, stacklevel=2)


def no_mujoco_log_file() -> None:
    """Stops MuJoCo writing warnings to `MUJOCO_LOG.TXT` in the current directory (process-wide).

    MuJoCo's default handler prints a warning and appends it to that file; with `mujoco.MjLogConfig`
    (MuJoCo >= 3.17) only the file output is switched off, and only while it is at its default
    (a log file a user configured is kept). Older MuJoCo has no such switch: there a warning handler
    that re-issues MuJoCo warnings as Python `RuntimeWarning`s is installed, unless one is set.
    """
    try:
        import mujoco
    except ImportError:
        return
    config_cls = getattr(mujoco, "MjLogConfig", None)
    if config_cls is not None:
        config = config_cls.get()
        if config.logto_file and config.logfile == _MUJOCO_DEFAULT_LOG:
            config.logto_file = False
            config_cls.set(config)
        return
    get_handler = getattr(mujoco, "get_mju_user_warning", None)
    if get_handler is not None and get_handler() is None:
        mujoco.set_mju_user_warning(_warn)


@contextlib.contextmanager
def mujoco_compiler_warnings_once(key: str) -> Iterator[None]:
    """MuJoCo's console warnings as usual for the process' first block of ``key`` (an env id),
    switched off (``MjLogConfig.logto_console``) for its later ones: building the same env again
    compiles the same model, whose warnings have been shown. Warnings raised after the block (while
    stepping) print as usual. A no-op without MuJoCo loaded or before MuJoCo 3.17 (no log config)."""
    config_cls = getattr(sys.modules.get("mujoco"), "MjLogConfig", None)
    if key not in _BUILT_ONCE or config_cls is None:
        yield
        _BUILT_ONCE.add(key)
        return
    config = config_cls.get()
    console = config.logto_console
    config.logto_console = False
    config_cls.set(config)
    try:
        yield
    finally:
        config = config_cls.get()
        config.logto_console = console
        config_cls.set(config)
