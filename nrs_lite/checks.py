"""Predicates for argument and config checks.

Python's ``bool`` is an ``int``, so ``isinstance(True, int)`` holds and a YAML ``true`` would pass
for a step count or a scale. Every check in the kit that asks for a number uses these two
instead, so that a flag where a number belongs gets the check's one-line error.
"""

from __future__ import annotations

import numbers


def is_int(value) -> bool:
    """True for an integer (Python or numpy) that is not a bool."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def is_number(value) -> bool:
    """True for a real number (int or float, Python or numpy) that is not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)
