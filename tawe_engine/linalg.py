"""Small dense linear algebra for the 250 Hz kernels (numba, no allocation beyond the caller's
scratch)."""

from __future__ import annotations

import numba as nb
import numpy as np
from numpy.typing import NDArray

__all__ = ["solve_square"]

Array = NDArray[np.float64]


@nb.njit(cache=True)
def solve_square(A: Array, B: Array, LU: Array, X: Array) -> bool:
    """X = A⁻¹ B for A (n,n), B (n,m) by Gaussian elimination with partial pivoting in the
    scratch LU (n,n); False if a pivot is below 1e-12 (singular)."""
    n = A.shape[0]
    m = B.shape[1]
    for i in range(n):
        for j in range(n):
            LU[i, j] = A[i, j]
        for j in range(m):
            X[i, j] = B[i, j]
    for k in range(n):
        p = k
        big = abs(LU[k, k])
        for i in range(k + 1, n):
            if abs(LU[i, k]) > big:
                big = abs(LU[i, k])
                p = i
        if big < 1e-12:
            return False
        if p != k:
            for j in range(n):
                LU[k, j], LU[p, j] = LU[p, j], LU[k, j]
            for j in range(m):
                X[k, j], X[p, j] = X[p, j], X[k, j]
        for i in range(k + 1, n):
            f = LU[i, k] / LU[k, k]
            for j in range(k, n):
                LU[i, j] -= f * LU[k, j]
            for j in range(m):
                X[i, j] -= f * X[k, j]
    for k in range(n - 1, -1, -1):
        for j in range(m):
            s = X[k, j]
            for i in range(k + 1, n):
                s -= LU[k, i] * X[i, j]
            X[k, j] = s / LU[k, k]
    return True
