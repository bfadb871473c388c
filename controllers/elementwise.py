"""The few elementwise functions the per-pose formulas need, for numpy arrays or for plain floats.

The geometry and the observation are written once against an ``Ops``: a batch runs them on (N,)
arrays (``ARRAY_OPS``), a single pose, the 20 Hz loop's case, on Python floats (``FLOAT_OPS``),
where each numpy call on a one-element array costs ten to twenty times its arithmetic.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np


class Ops(NamedTuple):
    cos: Callable
    sin: Callable
    atan: Callable
    where: Callable
    """where(condition, a, b)"""
    minimum: Callable
    maximum: Callable


ARRAY_OPS = Ops(np.cos, np.sin, np.arctan, np.where, np.minimum, np.maximum)
FLOAT_OPS = Ops(math.cos, math.sin, math.atan, lambda c, a, b: a if c else b, min, max)


def wrap(a):
    """Wrap an angle to [-pi, pi) (``%`` is numpy's mod on arrays, Python's on floats: the same rule)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def ops_for(*values) -> Ops:
    """FLOAT_OPS when every value is a plain Python number, else ARRAY_OPS."""
    return FLOAT_OPS if all(type(v) in (float, int) for v in values) else ARRAY_OPS


def first_float(a) -> float:
    """One pose's value as a float: a float itself, or the element of a (1,) array."""
    return a if type(a) is float else float(np.ravel(a)[0])


def clip(x, lo, hi, ops: Ops):
    """min(max(x, lo), hi) elementwise (np.clip's result, also for floats)."""
    return ops.minimum(ops.maximum(x, lo), hi)
