"""Named layouts of the OCP's decision and parameter vectors.

A ``Layout`` names consecutive blocks of a vector (``Layout(theta=n, dtheta=n, tau=n)``); the
decision vector of a collocation NLP is the knot layout repeated for every knot (knot major, as
``ca.vec`` of an (nz, K) matrix).  Build, bounds, guess, parameters and result use the same names,
so no offset is written twice.  (Hand-written rather than CasADi's struct tools, which exist
only in the Python layer of older releases, or ``ca.Opti``, whose per-solve overhead costs the
warm-start speed measured in bench/bench_planner.py.)
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np


class Layout:
    """Consecutive named blocks of a vector, in the order given: ``Layout(a=2, b=3)``."""

    def __init__(self, **sizes: int) -> None:
        self.sizes = {k: int(v) for k, v in sizes.items()}
        self.slices: dict[str, slice] = {}
        off = 0
        for k, v in self.sizes.items():
            self.slices[k] = slice(off, off + v)
            off += v
        self.size = off

    def __getitem__(self, name: str) -> slice:
        return self.slices[name]

    def split(self, X: Any) -> dict[str, Any]:
        """Rows of ``X`` (a vector, or a matrix with one column per knot) by block name."""
        return {k: X[s, :] if _is_matrix(X) else X[s] for k, s in self.slices.items()}

    def stack(self, **parts: Any) -> Any:
        """The vector (or matrix, one column per knot) from named blocks, in layout order; a
        missing block is zero.  Works for numbers and CasADi symbols."""
        unknown = set(parts) - set(self.sizes)
        if unknown:
            raise KeyError(f"unknown blocks {sorted(unknown)}: layout has {list(self.sizes)}")
        if any(isinstance(v, (ca.SX, ca.MX)) for v in parts.values()):
            cols = max((v.shape[1] for v in parts.values()), default=1)
            return ca.vertcat(*[parts[k] if k in parts else ca.SX.zeros(n, cols)
                                for k, n in self.sizes.items()])
        ref = next(iter(parts.values())) if parts else np.zeros(0)
        cols = np.asarray(ref).shape[1] if np.ndim(ref) == 2 else None
        out = np.zeros((self.size, cols) if cols else self.size)
        for k, v in parts.items():
            out[self.slices[k]] = v
        return out

    def full(self, value: float, cols: int | None = None, **parts: Any) -> np.ndarray:
        """Numbers: every entry ``value`` except the named blocks (broadcast per knot column)."""
        out = np.full((self.size, cols) if cols else self.size, float(value))
        for k, v in parts.items():
            v = np.asarray(v, float)
            out[self.slices[k]] = v[:, None] if cols and v.ndim == 1 else v
        return out


def _is_matrix(X: Any) -> bool:
    if isinstance(X, (ca.SX, ca.MX, ca.DM)):
        return X.shape[1] > 1
    return np.ndim(X) == 2
