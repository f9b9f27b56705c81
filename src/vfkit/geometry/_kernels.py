"""Compiled closest-point kernels over a polyline indexed by scipy's cKDTree.

The index is built by :class:`scipy.spatial.cKDTree` over sample points laid along every
segment at a spacing of at most ``h``; its node structure is flattened into arrays
(:func:`flatten_kdtree`) so that the branch-and-bound query runs compiled, in a few
hundred nanoseconds, inside the 1 kHz control tick.

Exactness: every point of a segment lies within ``h/2`` of one of that segment's samples,
so a node whose bounding box is farther than ``best + h/2`` from the query cannot hold a
sample of a segment closer than ``best``; pruning such nodes never loses the answer.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from vfkit._jit import jit

_STACK = 256


def flatten_kdtree(tree: cKDTree) -> tuple[np.ndarray, ...]:
    """Flatten a cKDTree into (lo, hi, start, end, left, right) node arrays (preorder)."""
    st_l, en_l, le_l, ri_l = [], [], [], []
    todo = [(tree.tree, -1, 0)]  # (node, parent index, 0 = left child / 1 = right child)
    while todo:
        node, parent, side = todo.pop()
        i = len(st_l)
        st_l.append(node.start_idx)
        en_l.append(node.end_idx)
        le_l.append(-1)
        ri_l.append(-1)
        if parent >= 0:
            (le_l if side == 0 else ri_l)[parent] = i
        if node.split_dim != -1:
            todo.append((node.greater, i, 1))
            todo.append((node.lesser, i, 0))
    start = np.asarray(st_l, dtype=np.int64)
    end = np.asarray(en_l, dtype=np.int64)
    left = np.asarray(le_l, dtype=np.int64)
    right = np.asarray(ri_l, dtype=np.int64)
    lo, hi = _node_boxes(np.ascontiguousarray(tree.data[tree.indices]), start, end, left, right)
    return lo, hi, start, end, left, right


@jit
def _node_boxes(data, start, end, left, right):
    """Bounding boxes of every node: leaves from their points, parents from their children."""
    m = start.shape[0]
    lo = np.empty((m, 3))
    hi = np.empty((m, 3))
    for i in range(m - 1, -1, -1):  # preorder: children come after their parent
        if left[i] < 0:
            for j in range(3):
                lo[i, j] = np.inf
                hi[i, j] = -np.inf
            for s in range(start[i], end[i]):
                for j in range(3):
                    lo[i, j] = min(lo[i, j], data[s, j])
                    hi[i, j] = max(hi[i, j], data[s, j])
        else:
            for j in range(3):
                lo[i, j] = min(lo[left[i], j], lo[right[i], j])
                hi[i, j] = max(hi[left[i], j], hi[right[i], j])
    return lo, hi


@jit(inline="always")
def _seg_dist2(px, py, pz, A, D, L2, k):
    """Squared distance from (px, py, pz) to segment k and its parameter t in [0, 1]."""
    t = ((px - A[k, 0]) * D[k, 0] + (py - A[k, 1]) * D[k, 1] + (pz - A[k, 2]) * D[k, 2]) / L2[k]
    if t < 0.0:
        t = 0.0
    elif t > 1.0:
        t = 1.0
    dx = A[k, 0] + t * D[k, 0] - px
    dy = A[k, 1] + t * D[k, 1] - py
    dz = A[k, 2] + t * D[k, 2] - pz
    return dx * dx + dy * dy + dz * dz, t


@jit(inline="always")
def _axis_gap2(x, lo, hi):
    if x < lo:
        return (lo - x) * (lo - x)
    if x > hi:
        return (x - hi) * (x - hi)
    return 0.0


@jit(inline="always")
def _box_dist2(px, py, pz, lo, hi, i):
    return (
        _axis_gap2(px, lo[i, 0], hi[i, 0])
        + _axis_gap2(py, lo[i, 1], hi[i, 1])
        + _axis_gap2(pz, lo[i, 2], hi[i, 2])
    )


def pack_index(A, D, L2, U, VT, lo, hi, half_h, sample_seg, start, end, left, right):
    """Pack a polyline index into one float and one int array (cheap to pass to kernels).

    F = [A (M,3), D (M,3), L2 (M), U (M,3), VT (V,3), lo (K,3), hi (K,3), half_h],
    Iv = [M, V, K, S, sample_seg (S), start (K), end (K), left (K), right (K)].
    """
    M, V, K, S = A.shape[0], VT.shape[0], lo.shape[0], sample_seg.shape[0]
    F = np.concatenate([np.ravel(x) for x in (A, D, L2, U, VT, lo, hi)] + [[half_h]])
    Iv = np.concatenate([[M, V, K, S], sample_seg, start, end, left, right]).astype(np.int64)
    return np.ascontiguousarray(F), np.ascontiguousarray(Iv)


@jit(inline="always")
def unpack_index(F, Iv):
    """Views (A, D, L2, U, VT, lo, hi, half_h, sample_seg, start, end, left, right)."""
    M, V, K, S = Iv[0], Iv[1], Iv[2], Iv[3]
    o = 0
    A = F[o : o + 3 * M].reshape((M, 3))
    o += 3 * M
    D = F[o : o + 3 * M].reshape((M, 3))
    o += 3 * M
    L2 = F[o : o + M]
    o += M
    U = F[o : o + 3 * M].reshape((M, 3))
    o += 3 * M
    VT = F[o : o + 3 * V].reshape((V, 3))
    o += 3 * V
    lo = F[o : o + 3 * K].reshape((K, 3))
    o += 3 * K
    hi = F[o : o + 3 * K].reshape((K, 3))
    o += 3 * K
    half_h = F[o]
    j = 4
    sample_seg = Iv[j : j + S]
    j += S
    start = Iv[j : j + K]
    j += K
    end = Iv[j : j + K]
    j += K
    left = Iv[j : j + K]
    j += K
    right = Iv[j : j + K]
    return A, D, L2, U, VT, lo, hi, half_h, sample_seg, start, end, left, right


def new_stack() -> tuple[np.ndarray, np.ndarray]:
    """Scratch buffers for :func:`closest_segment` (node ids, squared box distances)."""
    return np.empty(_STACK, dtype=np.int64), np.empty(_STACK, dtype=np.float64)


@jit
def closest_segment(px, py, pz, F, Iv, hint, stack, sdist):
    """Exact closest point of p = (px, py, pz) on the polyline: returns (segment k, t in
    [0,1], dist²). The point comes as scalars, so that one compiled code serves every
    caller whatever its array layout.

    ``F``/``Iv`` come from :func:`pack_index`; ``hint`` is a segment to start from (the
    previous answer makes the search short); ``stack``/``sdist`` are scratch buffers from
    :func:`new_stack`.
    """
    A, D, L2, _, _, lo, hi, half_h, sample_seg, start, end, left, right = unpack_index(F, Iv)
    best_k = hint
    best_d2, best_t = _seg_dist2(px, py, pz, A, D, L2, hint)
    stack[0] = 0
    sdist[0] = _box_dist2(px, py, pz, lo, hi, 0)
    top = 1
    while top > 0:
        top -= 1
        i = stack[top]
        bound = np.sqrt(best_d2) + half_h
        if sdist[top] > bound * bound:
            continue
        li = left[i]
        if li < 0:
            last = -1
            for s in range(start[i], end[i]):
                k = sample_seg[s]
                if k == last:
                    continue
                last = k
                d2, t = _seg_dist2(px, py, pz, A, D, L2, k)
                if d2 < best_d2:
                    best_d2 = d2
                    best_t = t
                    best_k = k
        else:
            ri = right[i]
            dl = _box_dist2(px, py, pz, lo, hi, li)
            dr = _box_dist2(px, py, pz, lo, hi, ri)
            b2 = bound * bound
            if dl <= dr:
                near, dn, far, df = li, dl, ri, dr
            else:
                near, dn, far, df = ri, dr, li, dl
            # push the farther child first so the nearer one is searched first
            if df <= b2:
                stack[top] = far
                sdist[top] = df
                top += 1
            if dn <= b2:
                stack[top] = near
                sdist[top] = dn
                top += 1
    return best_k, best_t, best_d2


@jit
def closest_many(P, F, Iv, out_k, out_t, out_d2):
    """Vectorised :func:`closest_segment` over P (N, 3); each query seeds from the previous."""
    hint = 0
    stack = np.empty(_STACK, dtype=np.int64)
    sdist = np.empty(_STACK, dtype=np.float64)
    for n in range(P.shape[0]):
        k, t, d2 = closest_segment(P[n, 0], P[n, 1], P[n, 2], F, Iv, hint, stack, sdist)
        out_k[n] = k
        out_t[n] = t
        out_d2[n] = d2
        hint = k


@jit
def winding_number(q2, V2):
    """Winding number of closed polygon V2 (M, 2) (implicitly closed) about the point q2 (2,)."""
    wn = 0
    m = V2.shape[0]
    for i in range(m):
        x0 = V2[i, 0] - q2[0]
        y0 = V2[i, 1] - q2[1]
        j = i + 1 if i + 1 < m else 0
        x1 = V2[j, 0] - q2[0]
        y1 = V2[j, 1] - q2[1]
        cross = x0 * y1 - x1 * y0
        if y0 <= 0.0:
            if y1 > 0.0 and cross > 0.0:
                wn += 1
        elif y1 <= 0.0 and cross < 0.0:
            wn -= 1
    return wn
