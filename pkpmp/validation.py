"""Checks of user-supplied values and sizes, shared by every boundary (configs, loaders, the CLI).

Numbers: :func:`number`, :func:`integer` and :func:`vector` turn a value into a float, int or
``(n,)`` array, or raise :class:`~pkpmp.errors.ConfigError` naming the value, what is valid and,
for a value out of range, the nearest valid one.

Memory: :func:`check_memory` compares an allocation estimate with :func:`memory_budget` *before*
anything is allocated, so a request that would need tens of gigabytes is refused with its estimate
instead of exhausting the machine. The budget is ``$PKPMP_MEMORY_BUDGET`` (bytes, or with a suffix:
``512M``, ``8G``) or, by default, half the physical memory, at most 8 GiB.
"""

from __future__ import annotations

import math
import numbers
import os

import numpy as np

from pkpmp.errors import BudgetError, ConfigError

__all__ = ["number", "integer", "vector", "memory_budget", "check_memory", "format_bytes"]

_DEFAULT_BUDGET_CAP = 8 * 1024**3


def _range_text(lo: float | None, hi: float | None, lo_open: bool, hi_open: bool) -> str:
    left = "(" if lo_open else "["
    right = ")" if hi_open else "]"
    return f"{left}{'-inf' if lo is None else f'{lo:g}'}, {'inf' if hi is None else f'{hi:g}'}{right}"


def number(
    name: str,
    value: object,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    unit: str = "",
) -> float:
    """``value`` as a finite float inside the range, or :class:`ConfigError`.

    Args:
        name: what the value is, as the user knows it (``"dt"``, ``"--tau"``).
        lo: lower bound (``None`` for none); ``lo_open`` excludes the bound itself.
        hi: upper bound (``None`` for none); ``hi_open`` excludes the bound itself.
        unit: printed after the range (``"s"``, ``"1/s"``).
    """
    u = f" {unit}" if unit else ""
    valid = f"a finite number in {_range_text(lo, hi, lo_open, hi_open)}{u}"
    if isinstance(value, bool) or not isinstance(value, (numbers.Real, np.ndarray, np.generic)):
        raise ConfigError(f"{name} must be {valid}; got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{name} must be {valid}; got {value!r}") from e
    if not math.isfinite(v):
        raise ConfigError(f"{name} must be {valid}; got {v}")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise ConfigError(f"{name} = {v:g} is out of range: it must be {valid}")
    if hi is not None and (v > hi or (hi_open and v == hi)):
        raise ConfigError(f"{name} = {v:g} is out of range: it must be {valid}")
    return v


def integer(name: str, value: object, *, lo: int | None = None, hi: int | None = None) -> int:
    """``value`` as an int inside ``[lo, hi]``, or :class:`ConfigError` (floats must be integral)."""
    valid = f"an integer in {_range_text(lo, hi, False, False)}"
    if isinstance(value, bool) or not isinstance(value, (numbers.Real, np.generic)):
        raise ConfigError(f"{name} must be {valid}; got {value!r}")
    if isinstance(value, (numbers.Integral, np.integer)):
        v = int(value)
    else:
        f = float(value)
        if not (math.isfinite(f) and f == int(f)):
            raise ConfigError(f"{name} must be {valid}; got {value!r}")
        v = int(f)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ConfigError(f"{name} = {v} is out of range: it must be {valid}")
    return v


def vector(
    name: str,
    value: object,
    n: int,
    *,
    lo: float | None = None,
    hi: float | None = None,
    hi_open: bool = False,
    unit: str = "",
) -> np.ndarray:
    """A scalar or ``n`` values as a finite ``(n,)`` float array inside the range."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{name} must be a finite scalar or {n} values; got {value!r}") from e
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ConfigError(f"{name} must be a finite scalar or {n} values; got shape {arr.shape}")
    for i, v in enumerate(arr):
        number(f"{name}[{i}]" if n > 1 else name, v, lo=lo, hi=hi, hi_open=hi_open, unit=unit)
    return arr


def _parse_bytes(text: str) -> int:
    t = text.strip().upper().removesuffix("B").removesuffix("I")
    scale = {"K": 1024, "M": 1024**2, "G": 1024**3, "T": 1024**4}
    mult = scale.get(t[-1:], 1)
    digits = t[:-1] if t[-1:] in scale else t
    try:
        v = float(digits) * mult
    except ValueError as e:
        raise ConfigError(f"PKPMP_MEMORY_BUDGET={text!r} is not a size; write e.g. 4G, 512M or 1000000000") from e
    if not (math.isfinite(v) and v > 0):
        raise ConfigError(f"PKPMP_MEMORY_BUDGET={text!r} must be a positive size (e.g. 4G)")
    return int(v)


def memory_budget() -> int:
    """Bytes one pkpmp request may allocate: ``$PKPMP_MEMORY_BUDGET``, else half the RAM, at most 8 GiB."""
    env = os.environ.get("PKPMP_MEMORY_BUDGET")
    if env:
        return _parse_bytes(env)
    try:
        ram = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):  # not POSIX
        return _DEFAULT_BUDGET_CAP
    return int(min(_DEFAULT_BUDGET_CAP, ram // 2))


def format_bytes(n: float) -> str:
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{int(n)} B"


def check_memory(nbytes: float, what: str, hint: str = "") -> None:
    """Refuse an allocation of about ``nbytes`` for ``what`` if it exceeds :func:`memory_budget`.

    Raises:
        BudgetError: with the estimate, the budget and ``hint`` (what to change).
    """
    budget = memory_budget()
    if not nbytes <= budget:  # also refuses NaN estimates
        raise BudgetError(
            f"{what} would need about {format_bytes(nbytes)}, over the memory budget of {format_bytes(budget)}"
            + (f"; {hint}" if hint else "")
            + " (set PKPMP_MEMORY_BUDGET to change the budget)"
        )
