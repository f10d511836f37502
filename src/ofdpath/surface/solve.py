"""Linear solvers of the flattening stage: the SPD and Dirichlet back-ends and their choice.

:func:`solve_spd` solves a symmetric positive definite system with our multifrontal Cholesky
(:mod:`ofdpath.surface.cholesky`), libigl, cholespy or SuperLU, in the order of
bench/bench_flatten.py's figures, each result checked before it is accepted;
:func:`solve_dirichlet` solves the interior block of a Laplacian (symmetric or not).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from cholespy import CholeskySolverD, MatrixType

from ofdpath._types import FloatArray
from ofdpath.errors import MeshError
from ofdpath.surface import cholesky

SOLVERS = ("auto", "multifrontal", "libigl", "cholespy", "scipy")
# From this many unknowns "auto" starts with our multifrontal Cholesky (bench/bench_flatten.py:
# below it libigl is as fast and its factorisation has no numba start-up).
MULTIFRONTAL_MIN = 20000


def solve_spd(A: sp.spmatrix, B: FloatArray, solver: str,
              P: FloatArray | None = None) -> tuple[FloatArray, str]:
    """Solve A X = B for a symmetric positive definite A.

    ``auto`` tries, in the order of bench/bench_flatten.py's figures: from MULTIFRONTAL_MIN
    unknowns with positions ``P``, our nested-dissection multifrontal Cholesky
    (:mod:`ofdpath.surface.cholesky`); then libigl (Eigen's simplicial Cholesky), cholespy (CHOLMOD)
    and SuperLU. A result that is not finite or leaves a large residual goes to the next
    solver.
    """
    B = np.ascontiguousarray(B, dtype=np.float64)
    if P is not None and (solver == "multifrontal" or
                          (solver == "auto" and A.shape[0] >= MULTIFRONTAL_MIN)):
        try:
            X = cholesky.factor(A, P).solve(B)
            if X.shape == B.shape and _good(A, X, B):
                return X, "multifrontal"
        except np.linalg.LinAlgError:
            pass
    if solver in ("auto", "libigl"):
        try:
            # libigl costs 90 ms of import (python -X importtime, after numpy and scipy) and
            # only meshes below MULTIFRONTAL_MIN unknowns reach it.
            import igl

            X = np.asarray(igl.min_quad_with_fixed(
                A.tocsc(), -B, np.zeros(0, dtype=np.int64), np.zeros((0, B.shape[1])), pd=True))
            if X.shape == B.shape and _good(A, X, B):
                return X, "libigl"
        except (ImportError, ValueError, RuntimeError, TypeError):
            pass
    if solver in ("auto", "cholespy"):
        try:
            coo = A.tocoo()
            ch = CholeskySolverD(A.shape[0], coo.row.astype(np.int32), coo.col.astype(np.int32),
                                 coo.data.astype(np.float64), MatrixType.COO)
            X = np.zeros_like(B)
            ch.solve(B, X)
            if _good(A, X, B):
                return X, "cholespy"
        except (ValueError, RuntimeError):
            pass
    X = spla.spsolve(A.tocsc(), B)
    return np.asarray(X).reshape(B.shape), "scipy-superlu"


def _good(A: sp.csr_matrix, X: FloatArray, B: FloatArray) -> bool:
    if not np.all(np.isfinite(X)):
        return False
    r = np.abs(A @ X - B).max()
    scale = abs(A).max() * max(np.abs(X).max(), 1e-300) + np.abs(B).max()
    return bool(r <= 1e-8 * scale)



def solve_dirichlet(A: sp.csr_matrix, rhs: FloatArray, *, symmetric: bool,
                     solver: str, P: FloatArray | None = None) -> tuple[FloatArray, str]:
    """Solve A X = rhs (the free block of a Laplacian and its boundary terms); ``P`` are the
    free vertices' positions (for the multifrontal solver's dissection)."""
    if symmetric:
        X, name = solve_spd(A, rhs, solver, P)
    else:
        X = spla.splu(A.tocsc()).solve(rhs)
        name = "scipy-splu"
    if not np.all(np.isfinite(X)):
        raise MeshError("mesh: part of the surface is not connected to the outer boundary loop "
                        "(the harmonic map is undefined there)")
    return X, name
