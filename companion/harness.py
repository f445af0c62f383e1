"""Where the simulation harness lives: ``companion.sitl`` installed, ``sitl`` in a checkout.

The repository keeps the harness (kinematic simulator, fake PX4, replays) in its top-level
``sitl/`` folder; the wheel installs that folder as ``companion.sitl`` (``pyproject.toml``
``package-dir``), so no generic top-level ``sitl`` package lands in site-packages. The
commands that need it (``sim``, ``replay``, ``fake-px4``, ``faults``, ``bench``) import it
through :func:`harness`, which finds either. The flight program (``fly``, ``mocap``) never
imports it.
"""

from __future__ import annotations

import importlib
from types import ModuleType


def harness(module: str) -> ModuleType:
    """The harness module ``module`` (e.g. ``"kinematic"``, ``"fake_px4.entry"``)."""
    try:
        return importlib.import_module(f"companion.sitl.{module}")
    except ModuleNotFoundError as e:
        if e.name not in ("companion.sitl", f"companion.sitl.{module.split('.')[0]}"):
            raise  # the harness is there, something it imports is not
    return importlib.import_module(f"sitl.{module}")
