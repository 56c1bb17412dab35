"""Small dense linear systems inside compiled kernels: the normal equations of a star's centroid fit
(measure/gauss_fit_kernel.py) and of a plate solution (adjust/plate_model.py), 4-6 unknowns.

Written by hand because the systems are solved inside compiled loops, thousands of times an image: NumPy's
``linalg.solve`` takes 9.5 us a call from Python on a 5 x 5 system whose arithmetic is ~0.1 us, and Numba's
``np.linalg.solve`` raises on a singular matrix where the fits must go on (the centroid fit marks its star failed,
the plate fit raises its damping), as they do with LAPACK's ``LinAlgError``.
"""

from __future__ import annotations

import numba

__all__ = ["solve_small"]


@numba.njit(cache=True, nogil=True)
def solve_small(M, b, x):
    """x = M^-1 b for a small dense M (n, n) by Gaussian elimination with partial pivoting (LAPACK gesv's
    algorithm); False where a pivot is exactly zero (a singular matrix, as gesv reports it). M and b are
    overwritten."""
    n = b.size
    for col in range(n):
        piv = col
        for r in range(col + 1, n):
            if abs(M[r, col]) > abs(M[piv, col]):
                piv = r
        if M[piv, col] == 0.0:
            return False
        if piv != col:
            for c in range(n):
                M[col, c], M[piv, c] = M[piv, c], M[col, c]
            b[col], b[piv] = b[piv], b[col]
        for r in range(col + 1, n):
            f = M[r, col] / M[col, col]
            for c in range(col, n):
                M[r, c] -= f * M[col, c]
            b[r] -= f * b[col]
    for r in range(n - 1, -1, -1):
        acc = b[r]
        for c in range(r + 1, n):
            acc -= M[r, c] * x[c]
        x[r] = acc / M[r, r]
    return True
