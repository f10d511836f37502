"""Sparse Cholesky factorisation of mesh Laplacians: nested dissection + multifrontal.

The harmonic map of a million-triangle mesh solves one symmetric positive definite system
of half a million unknowns. The simplicial factorisations the wheels offer (Eigen through
libigl, CHOLMOD's simplicial path through cholespy) spend several seconds on it, one
column at a time. Here the unknowns are ordered by geometric nested dissection (recursive
bisection of the vertex positions, each cut's separator numbered after both halves), which
on a surface mesh gives the fill of an optimal planar ordering, and the factor is built
multifrontally: every node of the dissection tree factors one small dense front with LAPACK
and passes its Schur complement to its parent. Dense kernels do the flops, so the work goes
at BLAS speed instead of the sparse inner loops' speed.

``factor(A, P)`` returns a :class:`Factor` whose ``solve(B)`` solves ``A X = B``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.linalg.blas import dsyrk, dtrsm
from scipy.linalg.lapack import dpotrf

from ofdpath import _jit
from ofdpath._types import FloatArray, IntArray

LEAF = 24   # unknowns per leaf of the dissection tree (bench/bench_flatten.py: 16-32 fastest)


@dataclass
class Factor:
    """``A[perm][:, perm] = L L^T``, L stored per dissection node in flat buffers.

    Node ``k`` owns pivots ``lo[k]..hi[k] - 1``; its update rows are
    ``upd[ustart[k]:ustart[k] + ulen[k]]`` (pivot positions after ``hi[k]``, ascending). Its
    dense blocks of L, column-major: ``L11`` (s x s, lower) at ``off11[k]`` and ``L21``
    (ulen x s) at ``off21[k]``. ``order`` lists the nodes children first.
    """

    perm: IntArray
    order: IntArray
    lo: IntArray
    hi: IntArray
    upd: IntArray
    ustart: IntArray
    ulen: IntArray
    off11: IntArray
    off21: IntArray
    L11: FloatArray
    L21: FloatArray

    @property
    def n(self) -> int:
        return len(self.perm)

    @property
    def nnz(self) -> int:
        """Stored entries of L (dense blocks, the zero upper halves of L11 not counted)."""
        s = self.hi - self.lo
        return int((s * (s + 1) // 2).sum() + (s * self.ulen).sum())

    def solve(self, B: FloatArray) -> FloatArray:
        """X with A X = B, for B of shape (n,) or (n, k)."""
        B = np.asarray(B, dtype=np.float64)
        vec = B.ndim == 1
        Y = np.ascontiguousarray(B.reshape(self.n, -1)[self.perm])
        _kernels()[3](self.order, self.lo, self.hi, self.upd, self.ustart, self.ulen,
                      self.off11, self.off21, self.L11, self.L21, Y)
        X = np.empty_like(Y)
        X[self.perm] = Y
        return X.ravel() if vec else X


def factor(A: sp.spmatrix, P: FloatArray, *, leaf: int = LEAF) -> Factor:
    """Factor a symmetric positive definite ``A`` whose unknown ``i`` sits at point ``P[i]``.

    Parameters
    ----------
    A : (n, n) sparse, symmetric positive definite (both triangles stored)
    P : (n, d) float64, positions used for the dissection (vertex positions of the mesh)
    leaf : unknowns below which a subtree is not cut further

    Raises
    ------
    numpy.linalg.LinAlgError
        When a front is not positive definite (A is not SPD).
    """
    A = sp.csr_matrix(A)
    n = A.shape[0]
    kern = _kernels()
    perm, nodes = dissect(A, P, leaf=leaf)
    pos = np.empty(n, dtype=np.int64)
    pos[perm] = np.arange(n)
    # Lower triangle of the permuted matrix, by columns (rows >= column), in pivot positions.
    C = A.tocoo()
    r, c = pos[C.row], pos[C.col]
    keep = r >= c
    L = sp.csc_matrix((C.data[keep], (r[keep], c[keep])), shape=(n, n))
    L.sum_duplicates()
    L.sort_indices()
    indptr, indices, data = (L.indptr.astype(np.int64), L.indices.astype(np.int64),
                             np.ascontiguousarray(L.data, dtype=np.float64))
    K = len(nodes)
    lo, hi, parent = (np.ascontiguousarray(nodes[:, i]) for i in (1, 2, 3))
    # Children before parents: own ranges ascending, and among equal starts (a cut whose two
    # halves do not touch has an empty separator) the deeper node first.
    order = np.lexsort((-nodes[:, 4], lo))
    kid_order = np.argsort(parent, kind="stable")
    kid_ptr = np.searchsorted(parent[kid_order], np.arange(K + 1))   # children of k: kids[kid_ptr[k]:kid_ptr[k+1]]
    kids = kid_order.astype(np.int64)
    upd, ustart, ulen = kern[1](order, kids, kid_ptr, lo, hi, indptr, indices, n)
    s = hi - lo
    off11 = np.r_[0, np.cumsum(s * s)].astype(np.int64)
    off21 = np.r_[0, np.cumsum(s * ulen)].astype(np.int64)
    L11 = np.empty(int(off11[-1]))
    L21 = np.empty(int(off21[-1]))
    where = np.full(n, -1, dtype=np.int64)
    cb: dict[int, FloatArray] = {}
    for k in order:
        k = int(k)
        sk, bk = int(s[k]), int(ulen[k])
        U = upd[ustart[k]:ustart[k] + bk]
        F11 = np.zeros((sk, sk), order="F")
        F21 = np.zeros((bk, sk), order="F")
        F22 = np.zeros((bk, bk), order="F")
        kern[2](where, int(lo[k]), int(hi[k]), U, indptr, indices, data, F11, F21)
        for c in kids[kid_ptr[k]:kid_ptr[k + 1]]:
            Sc = cb.pop(int(c), None)
            if Sc is not None:
                Uc = upd[ustart[c]:ustart[c] + ulen[c]]
                kern[4](where, Uc, Sc, sk, F11, F21, F22)
        if sk:
            F11, info = dpotrf(F11, lower=1, clean=1, overwrite_a=1)
            if info != 0:
                raise np.linalg.LinAlgError("matrix is not positive definite")
            if bk:
                F21 = dtrsm(1.0, F11, F21, side=1, lower=1, trans_a=1, overwrite_b=1)
                F22 = dsyrk(-1.0, F21, beta=1.0, c=F22, lower=1, overwrite_c=1)
            L11[off11[k]:off11[k + 1]] = F11.ravel(order="F")
            L21[off21[k]:off21[k + 1]] = F21.ravel(order="F")
        if bk:
            if parent[k] < 0:
                raise np.linalg.LinAlgError("update rows left at the root of the dissection")
            cb[k] = F22
    return Factor(perm=perm, order=order.astype(np.int64), lo=lo, hi=hi, upd=upd,
                  ustart=ustart, ulen=ulen, off11=off11, off21=off21, L11=L11, L21=L21)


def dissect(A: sp.spmatrix, P: FloatArray, *, leaf: int = LEAF) -> tuple[IntArray, IntArray]:
    """Nested-dissection ordering of the graph of ``A`` by bisecting the points ``P``.

    Returns ``perm`` (pivot order: original index of each pivot) and ``nodes`` (k, 5) rows
    ``(range_start, own_start, own_end, parent, depth)``: node ``i`` owns pivots
    ``own_start..own_end - 1`` (its separator, or all of a leaf; empty where the two halves of
    a cut do not touch), and its subtree covers ``range_start..own_end - 1``; parent -1 and
    depth 0 at the root.
    """
    A = sp.csr_matrix(A)
    n = A.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 5), dtype=np.int64)
    kern = _kernels()[0]
    P = np.ascontiguousarray(P, dtype=np.float64).reshape(n, -1)
    if P.shape[1] < 3:
        P = np.column_stack([P, np.zeros((n, 3 - P.shape[1]))])
    perm, nodes, count = kern(P, A.indptr.astype(np.int64), A.indices.astype(np.int64),
                              max(int(leaf), 2))
    return perm, nodes[:count]


def _dissect_py(P, indptr, indices, leaf):  # pragma: no cover - compiled by numba
    n = P.shape[0]
    perm = np.arange(n)
    cap = 8 * (n // leaf) + 64
    nodes = np.empty((cap, 5), dtype=np.int64)
    stack = np.empty((cap, 3), dtype=np.int64)
    tag = np.full(n, -1, dtype=np.int64)
    right = np.zeros(n, dtype=np.bool_)
    buf = np.empty(n, dtype=np.int64)
    top = 0
    stack[0, 0], stack[0, 1], stack[0, 2] = 0, n, -1
    top = 1
    count = 0
    while top > 0:
        top -= 1
        lo, hi, par = stack[top, 0], stack[top, 1], stack[top, 2]
        k = count
        count += 1
        nodes[k, 0], nodes[k, 2], nodes[k, 3] = lo, hi, par
        nodes[k, 4] = 0 if par < 0 else nodes[par, 4] + 1
        size = hi - lo
        if size <= leaf:
            nodes[k, 1] = lo
            continue
        # Cut across the axis of largest extent, at the median.
        best, axis = -1.0, 0
        for d in range(3):
            mn, mx = np.inf, -np.inf
            for i in range(lo, hi):
                x = P[perm[i], d]
                mn = min(mn, x)
                mx = max(mx, x)
            if mx - mn > best:
                best, axis = mx - mn, d
        vals = np.empty(size)
        for i in range(size):
            vals[i] = P[perm[lo + i], axis]
        mid = size // 2
        # The median by selection (Hoare), in place on vals; np.partition compiles for seconds.
        left, rgt = 0, size - 1
        while left < rgt:
            pivot = vals[(left + rgt) // 2]
            i, j = left, rgt
            while i <= j:
                while vals[i] < pivot:
                    i += 1
                while vals[j] > pivot:
                    j -= 1
                if i <= j:
                    vals[i], vals[j] = vals[j], vals[i]
                    i += 1
                    j -= 1
            if mid <= j:
                rgt = j
            elif mid >= i:
                left = i
            else:
                break
        med = vals[mid]
        # The mid points below the median (ties at it filled in input order) go left.
        nb = 0
        for i in range(size):
            if vals[i] < med:
                nb += 1
        ties = mid - nb
        a, c = 0, mid
        for i in range(size):
            v = perm[lo + i]
            x = P[v, axis]
            if x < med or (x == med and ties > 0):
                if x == med:
                    ties -= 1
                buf[a] = v
                a += 1
            else:
                buf[c] = v
                c += 1
        for i in range(size):
            v = buf[i]
            tag[v] = k
            right[v] = i >= mid
        # Separator: the left vertices with a neighbour on the right.
        nl = 0
        ns = 0
        sep = np.empty(mid, dtype=np.int64)
        for i in range(mid):
            v = buf[i]
            cut = False
            for p in range(indptr[v], indptr[v + 1]):
                u = indices[p]
                if tag[u] == k and right[u]:
                    cut = True
                    break
            if cut:
                sep[ns] = v
                ns += 1
            else:
                perm[lo + nl] = v
                nl += 1
        for i in range(mid, size):
            perm[lo + nl + i - mid] = buf[i]
        own = hi - ns
        for i in range(ns):
            perm[own + i] = sep[i]
        nodes[k, 1] = own
        if own - (lo + nl) > 0:
            stack[top, 0], stack[top, 1], stack[top, 2] = lo + nl, own, k
            top += 1
        if nl > 0:
            stack[top, 0], stack[top, 1], stack[top, 2] = lo, lo + nl, k
            top += 1
    return perm, nodes, count


def _sift(a, root, end):  # pragma: no cover - compiled by numba
    """Sift a[root] down the max-heap a[:end]."""
    while 2 * root + 1 < end:
        ch = 2 * root + 1
        if ch + 1 < end and a[ch + 1] > a[ch]:
            ch += 1
        if a[root] >= a[ch]:
            return
        a[root], a[ch] = a[ch], a[root]
        root = ch


_sift_jit = _sift


def _symbolic_py(order, kids, kid_ptr, lo, hi, indptr, indices, n):  # pragma: no cover
    """Update rows of every node: its own columns' rows past it, and its children's."""
    K = lo.shape[0]
    mark = np.full(n, -1, dtype=np.int64)
    scratch = np.empty(n, dtype=np.int64)
    ustart = np.zeros(K, dtype=np.int64)
    ulen = np.zeros(K, dtype=np.int64)
    upd = np.empty(max(4 * n, 16), dtype=np.int64)
    w = 0
    for t in range(K):
        k = order[t]
        a, b = lo[k], hi[k]
        cnt = 0
        for col in range(a, b):
            for p in range(indptr[col], indptr[col + 1]):
                r = indices[p]
                if r >= b and mark[r] != k:
                    mark[r] = k
                    scratch[cnt] = r
                    cnt += 1
        for q in range(kid_ptr[k], kid_ptr[k + 1]):
            c = kids[q]
            for i in range(ustart[c], ustart[c] + ulen[c]):
                r = upd[i]
                if r >= b and mark[r] != k:
                    mark[r] = k
                    scratch[cnt] = r
                    cnt += 1
        # Heap sort of scratch[:cnt] (np.sort would add seconds of compilation).
        for root in range(cnt // 2 - 1, -1, -1):
            _sift_jit(scratch, root, cnt)
        for end in range(cnt - 1, 0, -1):
            scratch[0], scratch[end] = scratch[end], scratch[0]
            _sift_jit(scratch, 0, end)
        rows = scratch[:cnt]
        if w + cnt > upd.shape[0]:
            grown = np.empty(2 * (w + cnt), dtype=np.int64)
            grown[:w] = upd[:w]
            upd = grown
        upd[w:w + cnt] = rows
        ustart[k] = w
        ulen[k] = cnt
        w += cnt
    return upd[:w].copy(), ustart, ulen


def _assemble_py(where, lo, hi, U, indptr, indices, data, F11, F21):  # pragma: no cover
    """Front positions of the node's pivots and update rows; its own columns of A."""
    s = hi - lo
    for i in range(s):
        where[lo + i] = i
    for i in range(U.shape[0]):
        where[U[i]] = s + i
    for col in range(lo, hi):
        j = col - lo
        for p in range(indptr[col], indptr[col + 1]):
            f = where[indices[p]]
            if f < s:
                F11[f, j] += data[p]
            else:
                F21[f - s, j] += data[p]


def _extend_add_py(where, Uc, Sc, s, F11, F21, F22):  # pragma: no cover - compiled by numba
    """Add a child's Schur complement (lower triangle) into the parent's front."""
    b = Uc.shape[0]
    for j in range(b):
        fj = where[Uc[j]]
        for i in range(j, b):
            fi = where[Uc[i]]
            v = Sc[i, j]
            if fj < s:
                if fi < s:
                    F11[fi, fj] += v
                else:
                    F21[fi - s, fj] += v
            else:
                F22[fi - s, fj - s] += v


def _solve_py(order, lo, hi, upd, ustart, ulen, off11, off21, L11, L21, Y):  # pragma: no cover
    """Forward and back substitution through the nodes, in place on Y (n, k)."""
    K = order.shape[0]
    nr = Y.shape[1]
    for t in range(K):
        k = order[t]
        a, s, b = lo[k], hi[k] - lo[k], ulen[k]
        o11, o21, u0 = off11[k], off21[k], ustart[k]
        for j in range(s):
            d = L11[o11 + j * s + j]
            for q in range(nr):
                Y[a + j, q] /= d
            for i in range(j + 1, s):
                l = L11[o11 + j * s + i]
                for q in range(nr):
                    Y[a + i, q] -= l * Y[a + j, q]
            for i in range(b):
                l = L21[o21 + j * b + i]
                r = upd[u0 + i]
                for q in range(nr):
                    Y[r, q] -= l * Y[a + j, q]
    for t in range(K - 1, -1, -1):
        k = order[t]
        a, s, b = lo[k], hi[k] - lo[k], ulen[k]
        o11, o21, u0 = off11[k], off21[k], ustart[k]
        for j in range(s - 1, -1, -1):
            for i in range(b):
                l = L21[o21 + j * b + i]
                r = upd[u0 + i]
                for q in range(nr):
                    Y[a + j, q] -= l * Y[r, q]
            for i in range(j + 1, s):
                l = L11[o11 + j * s + i]
                for q in range(nr):
                    Y[a + j, q] -= l * Y[a + i, q]
            d = L11[o11 + j * s + j]
            for q in range(nr):
                Y[a + j, q] /= d


def _kernels():
    """(dissect, symbolic, assemble, solve, extend_add) compiled with numba."""
    k = _jit.compiled(globals(), ("_dissect_py", "_symbolic_py", "_assemble_py", "_solve_py",
                                  "_extend_add_py"), helpers={"_sift_jit": "_sift"})
    if k is None:  # pragma: no cover - numba is a dependency
        raise ImportError("the multifrontal Cholesky needs numba")
    return k
