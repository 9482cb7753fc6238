"""Several parameters at once: one dither frequency per axis, and the arithmetic of the state.

With n axes, axis i is dithered by a_i sin(w_i t) and demodulated by sin(w_i t). Averaged over
a common period, the product sin(w_i t) sin(w_j t) vanishes for w_i != w_j, which is what keeps
the axes apart; what breaks it is a frequency of y's other components landing on w_i:

* y holds, to second order in the dither, the sums and differences w_j +- w_k and the
  doubles 2 w_j. So w_i = w_j + w_k (or |w_j - w_k|) or w_i = 2 w_j puts a constant into the
  demodulated signal of axis i that is not its gradient. Refused within
  ``COMBINATION_TOLERANCE`` x the smallest frequency.
* The demodulated signal of axis i carries w_i +- w_j from the other axes; the low-pass must
  take them out, so its corner w_l must be below the smallest difference |w_i - w_j|.

``propose_frequencies(n, base)`` gives n frequencies in [base, 1.8 base]: every sum of two is
then >= 2 base and every double >= 2 base, above the whole set, so only the spacing matters.

The controller's state is a float per signal for one axis (exactly the scalar arithmetic the
schemes always had) and a numpy array for several, and a batch's (B, n) arrays (batch.py);
``SCALAR``, ``VECTOR`` and ``BATCH`` are the few operations whose spelling differs between
them, so the equations (equations.py) are written once.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np

COMBINATION_TOLERANCE = 0.1
SPREAD = 0.8  # propose_frequencies: the set spans [base, (1 + SPREAD) base]


def check_frequencies(omegas: Sequence[float], omega_l: float | None = None) -> None:
    """ValueError naming the colliding axes (1-based) if the set is not usable; see above."""
    n = len(omegas)
    if n < 2:
        return
    tolerance = COMBINATION_TOLERANCE * min(omegas)

    def axes(*indices: int) -> str:
        return ", ".join(f"omega[{i + 1}] = {omegas[i]:g}" for i in indices)

    for i, j in itertools.combinations(range(n), 2):
        if abs(omegas[i] - omegas[j]) <= tolerance:
            raise ValueError(f"parameter 'omega': {axes(i, j)} are not distinct (they must "
                             f"differ by more than {tolerance:g} rad/s)")
    for i, j in itertools.permutations(range(n), 2):
        if abs(omegas[i] - 2.0 * omegas[j]) <= tolerance:
            raise ValueError(f"parameter 'omega': {axes(i, j)}: omega[{i + 1}] is twice "
                             f"omega[{j + 1}] (within {tolerance:g} rad/s), so the second "
                             f"harmonic of axis {j + 1} reads as a gradient of axis {i + 1}")
    for i in range(n):
        for j, k in itertools.combinations([m for m in range(n) if m != i], 2):
            high, low = (j, k) if omegas[j] >= omegas[k] else (k, j)
            for combination, text in ((omegas[j] + omegas[k], f"omega[{j + 1}] + "
                                       f"omega[{k + 1}]"),
                                      (omegas[high] - omegas[low], f"omega[{high + 1}] - "
                                       f"omega[{low + 1}]")):
                if abs(omegas[i] - combination) <= tolerance:
                    raise ValueError(
                        f"parameter 'omega': {axes(i, j, k)}: omega[{i + 1}] = {text} (within "
                        f"{tolerance:g} rad/s), so their product in y reads as a gradient of "
                        f"axis {i + 1}")
    if omega_l is not None:
        spacing, (i, j) = min((abs(omegas[i] - omegas[j]), (i, j))
                              for i, j in itertools.combinations(range(n), 2))
        if not omega_l < spacing:
            raise ValueError(
                f"parameter 'omega_l' = {omega_l:g} must be below the smallest difference of "
                f"the dither frequencies, {spacing:g} rad/s ({axes(i, j)}), or the low-pass "
                "lets one axis's dither into the other's gradient")


def propose_frequencies(n: int, base: float) -> list[float]:
    """n dither frequencies in [base, (1 + SPREAD) base], evenly spaced: they pass
    ``check_frequencies`` for any w_l below the spacing SPREAD base / (n - 1)."""
    if n < 1 or not (base > 0.0 and math.isfinite(base)):
        raise ValueError(f"need n >= 1 axes and a base frequency > 0 (got n = {n}, "
                         f"base = {base!r})")
    if n == 1:
        return [float(base)]
    return [base * (1.0 + SPREAD * i / (n - 1)) for i in range(n)]


def number_text(value, spec: str = ".6g") -> str:
    """A float, or a value per axis as [a, b, ...], for logs, diagnostics and summaries."""
    if isinstance(value, (np.ndarray, list, tuple)) and np.ndim(value):
        return "[" + ", ".join(format(float(v), spec) for v in value) + "]"
    return format(float(value), spec)  # a number, or numpy's 0-d array of one


def relative_error(value, target) -> float:
    """|value - target| / |target|, with the Euclidean norm for a value per axis."""
    if np.ndim(value) == 0 and np.ndim(target) == 0:
        return float(abs(value - target) / abs(target))
    difference = np.asarray(value, dtype=float) - np.asarray(target, dtype=float)
    return float(np.linalg.norm(difference) / np.linalg.norm(np.asarray(target, dtype=float)))


class ScalarOps:
    """One axis: Python floats and the math module (the arithmetic of the scalar schemes)."""

    sin = staticmethod(math.sin)
    cos = staticmethod(math.cos)
    exp = staticmethod(math.exp)
    sqrt = staticmethod(math.sqrt)
    maximum = staticmethod(max)

    @staticmethod
    def clip(x: float, low: float, high: float) -> float:
        return min(max(x, low), high)

    @staticmethod
    def where(condition: bool, yes: float, no: float) -> float:
        return yes if condition else no

    @staticmethod
    def any(x) -> bool:
        return bool(x)

    @staticmethod
    def largest(x: float) -> float:
        return x

    @staticmethod
    def norm(x: float) -> float:
        return abs(x)

    @staticmethod
    def windup(raw: float, sent: float) -> int:
        """+1 where theta was clamped from above, -1 from below, 0 where it was not."""
        return int(sent < raw) - int(sent > raw)  # ints: numpy's bools do not subtract

    @staticmethod
    def full(value: float, axes: int) -> float:
        return float(value)

    @staticmethod
    def no_windup(axes: int) -> int:
        return 0

    @staticmethod
    def restore_windup(x: int) -> int:
        return x

    @staticmethod
    def of_axes(x: np.ndarray) -> float:
        """An array of one entry per axis (numpy's arithmetic) as the state holds it."""
        return float(x[0])

    @staticmethod
    def plain(x: float) -> float:
        return x

    @staticmethod
    def restore(x):
        return x


class VectorOps:
    """Several axes: numpy arrays, element by element."""

    sin = staticmethod(np.sin)
    clip = staticmethod(np.clip)
    where = staticmethod(np.where)

    @staticmethod
    def exp(x: float | np.ndarray) -> float | np.ndarray:
        """A measure shared by the axes is one number: math's exp is the cheaper there."""
        return math.exp(x) if isinstance(x, float) else np.exp(x)

    @staticmethod
    def any(x: np.ndarray) -> bool:
        return bool(x.any())

    @staticmethod
    def largest(x: np.ndarray) -> float:
        return float(x.max())

    @staticmethod
    def norm(x: np.ndarray) -> float:
        return math.sqrt(float(x @ x))

    @staticmethod
    def windup(raw: np.ndarray, sent: np.ndarray) -> np.ndarray:
        return np.sign(raw - sent).astype(np.int64)

    @staticmethod
    def full(value: float, axes: int) -> np.ndarray:
        return np.full(axes, value, dtype=float)

    @staticmethod
    def no_windup(axes: int) -> np.ndarray:
        return np.zeros(axes, dtype=np.int64)

    @staticmethod
    def restore_windup(x) -> np.ndarray:
        return np.asarray(x, dtype=np.int64)

    @staticmethod
    def of_axes(x: np.ndarray) -> np.ndarray:
        return x

    @staticmethod
    def plain(x: np.ndarray) -> list:
        """As a checkpoint holds it (JSON lists)."""
        return np.asarray(x).tolist()

    @staticmethod
    def restore(x) -> np.ndarray:
        return np.asarray(x, dtype=float) if isinstance(x, list) else x


class BatchOps:
    """B loops of n axes: numpy arrays of shape (B, n), and (B, 1) columns of one value per
    loop; a norm is over each loop's axes."""

    sin = staticmethod(np.sin)
    cos = staticmethod(np.cos)
    exp = staticmethod(np.exp)
    sqrt = staticmethod(np.sqrt)
    clip = staticmethod(np.clip)
    where = staticmethod(np.where)
    maximum = staticmethod(np.maximum)

    @staticmethod
    def norm(x: np.ndarray) -> np.ndarray:
        return np.sqrt((x * x).sum(axis=1, keepdims=True))

    @staticmethod
    def windup(raw: np.ndarray, sent: np.ndarray) -> np.ndarray:
        return np.sign(raw - sent)


SCALAR, VECTOR, BATCH = ScalarOps(), VectorOps(), BatchOps()


def ops_for(n: int):
    return SCALAR if n == 1 else VECTOR
