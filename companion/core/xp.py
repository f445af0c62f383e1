"""Array namespace dispatch: one body of math, two back ends.

The core is written once against a small namespace: numpy for arrays (the simulator runs
10,000 UAVs at a time) and the stdlib ``math`` module for plain floats (the companion runs one
UAV and a numpy call on a Python float costs ~1 us, twenty times a ``math`` call). Every core
function picks the namespace from its arguments with :func:`namespace`; the math stays identical.

Only what the core uses is here. ``where`` evaluates both branches in either back end, so
callers keep every branch finite (clip before ``sqrt``/``arccos``).
"""

from __future__ import annotations

import math
import operator
from types import SimpleNamespace
from typing import Any

import numpy as np


def _where(cond: bool, a: float, b: float) -> float:
    return a if cond else b


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _array_clip(x: Any, lo: Any, hi: Any) -> np.ndarray:
    """``np.clip`` for ``lo <= hi``, the same numbers at a quarter of its call cost on small arrays
    (numpy 2's clip dispatches through several Python layers: 8 us for two UAVs, 2 us this way)."""
    return np.minimum(np.maximum(x, lo), hi)


def _maximum(a: float, b: float) -> float:
    """``max(a, b)`` (the same choice, NaN included) at half its call cost: the builtin's
    argument parsing is most of a scalar step's ~40 comparisons."""
    return b if b > a else a


def _minimum(a: float, b: float) -> float:
    """``min(a, b)`` likewise."""
    return b if b < a else a


def _sign(x: float) -> float:
    return 1.0 if x > 0 else -1.0 if x < 0 else 0.0


def _sinc(x: float) -> float:
    return 1.0 - x * x / 6.0 if abs(x) < 1e-4 else math.sin(x) / x


scalar = SimpleNamespace(
    pi=math.pi,
    sqrt=math.sqrt,
    sin=math.sin,
    cos=math.cos,
    arctan2=math.atan2,
    arcsin=math.asin,
    arccos=math.acos,
    abs=abs,
    exp=math.exp,
    hypot=math.hypot,
    minimum=_minimum,
    maximum=_maximum,
    where=_where,
    clip=_clip,
    sign=_sign,
    mod=operator.mod,  # the C builtins, not Python wrappers: a call is most of their cost
    isfinite=math.isfinite,
    sinc=_sinc,  # sin(x) / x, unnormalised
    asarray=float,
    logical_and=lambda a, b: a and b,
    logical_or=lambda a, b: a or b,
    logical_not=operator.not_,
    all=bool,
    any=bool,
)

array = SimpleNamespace(
    pi=np.pi,
    sqrt=np.sqrt,
    sin=np.sin,
    cos=np.cos,
    arctan2=np.arctan2,
    arcsin=np.arcsin,
    arccos=np.arccos,
    abs=np.abs,
    exp=np.exp,
    hypot=np.hypot,
    minimum=np.minimum,
    maximum=np.maximum,
    where=np.where,
    clip=_array_clip,
    sign=np.sign,
    mod=np.mod,
    isfinite=np.isfinite,
    sinc=lambda x: np.sinc(np.asarray(x) / np.pi),
    asarray=lambda x: np.asarray(x, dtype=float),
    logical_and=np.logical_and,
    logical_or=np.logical_or,
    logical_not=np.logical_not,
    all=lambda x: bool(np.all(x)),
    any=lambda x: bool(np.any(x)),
)


_PLAIN = (float, int, bool)  # the companion's scalars: the common case, tested first by exact type


def namespace(*args: Any) -> SimpleNamespace:
    """``array`` if any argument is a numpy array (or list), else ``scalar``."""
    for a in args:
        if type(a) in _PLAIN:
            continue
        if isinstance(a, (np.ndarray, list, tuple)):
            return array
    return scalar


def wrap_pi(a: Any, xp: SimpleNamespace | None = None) -> Any:
    """Wrap an angle to (-pi, pi]."""
    xp = xp or namespace(a)
    w = xp.mod(a + xp.pi, 2.0 * xp.pi) - xp.pi
    return xp.where(w == -xp.pi, xp.pi, w)
