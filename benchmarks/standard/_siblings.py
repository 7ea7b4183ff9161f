"""The scripts of ``benchmarks/standard`` loaded by path under their own names: the directory is
no package, and ``benchmarks/thesis`` has scripts of the same names (``report``)."""

from __future__ import annotations

import importlib.util
import os

_HERE = os.path.dirname(os.path.abspath(__file__))


def load(name: str):
    """The module of ``benchmarks/standard/<name>.py``, imported as ``standard_<name>``."""
    spec = importlib.util.spec_from_file_location(f"standard_{name}", os.path.join(_HERE, f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
