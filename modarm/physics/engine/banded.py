"""The Hessian's envelope: a Cholesky factorization that skips what is known to be zero.

An arm's energy is a sum of pieces, each a function of a few coordinates (a module's,
an interface's two modules'), so its Hessian couples only the coordinates that share a
piece: in the order the model families number them (module by module, base to tip) it
is *banded*, module i coupled with i-1 and i+1 only.  A Cholesky factor has no entry
left of the first non-zero of each row of the matrix (its envelope), so factorizing
only the envelope does the dense factorization's arithmetic less the products of
zeros: the same factor, in time proportional to n·b² instead of n³ (b the band), which
is what keeps a long arm's Newton step linear in its length.

:class:`Envelope` is an arm's structure: one or more :class:`Profile` (an order of the
coordinates and each row's first column in it), each with the Hessian entries that must
be zero for the profile to hold the matrix.  The pattern is the union of every piece's
block (the pieces' coordinate maps: :meth:`~modarm.physics.assembly.Assembly.structure`);
a piece whose block spans the arm (the C3 chain's hold spring on the tip's turn Σψ
couples every module's ψ) is left out of a first, narrow profile, whose test is that
piece's far entries being zero at this state (the hold spring off: the usual case);
where they are not, the wide profile that has them is used.  Orders: the numbering as
given, or its reverse Cuthill–McKee order where that has the smaller envelope (the 3D
arm's plate coordinates come after every module's).

The rule between dense and envelope is the arithmetic: a profile is used where its
factorization costs at most :data:`DENSE_SHARE` of the dense one (short arms stay
dense, where the envelope saves nothing).  Both engines use the same profiles: the
Python engine through LAPACK's banded Cholesky (``dpbtrf``/``dpbtrs``) on the profile's
band, ``native.c`` through its own envelope loops.  The factorization of a symmetric
permutation of a matrix succeeds exactly where the matrix is positive definite, so the
stability test (Cholesky of Hs − ε·I) keeps its meaning.  Where it fails (H indefinite)
Newton's LU solve is LAPACK's band LU (``dgbsv``) on the same band, in both engines: the
dense LU was a long arm's static solve's last n³ cost.
"""
from __future__ import annotations

import ctypes
from collections import deque
from dataclasses import dataclass

import numpy as np

from .arrays import unique
from .blas import lapack

#: an envelope profile is used where its factorization's multiply-adds are at most this
#: share of the dense factorization's (n³/6)
DENSE_SHARE = 0.5
#: and only from this many coordinates: below it the dense loops are as fast (the C3 cap
#: opener's 29 coordinates stay dense, as they were)
ENVELOPE_MIN = 48
#: a piece is *wide* where its coordinates span more than this share of the arm's
WIDE_SPAN = 0.5

#: UPLO, N, KD, AB, LDAB, INFO
_PBTRF = lapack("dpbtrf", 6)
#: UPLO, N, KD, NRHS, AB, LDAB, B, LDB, INFO
_PBTRS = lapack("dpbtrs", 9)
#: JOBZ, UPLO, N, KD, AB, LDAB, W, Z, LDZ, WORK, INFO
_SBEV = lapack("dsbev", 11)
#: N, KL, KU, NRHS, AB, LDAB, IPIV, B, LDB, INFO
_GBSV = lapack("dgbsv", 10)


@dataclass(frozen=True, eq=False)
class Profile:
    """One order of the coordinates and the envelope of the Hessian's lower triangle in it.

    Attributes
    ----------
    perm : (n,) int64 ndarray
        Row i of the factor is coordinate ``perm[i]``.
    first : (n,) int64 ndarray
        The first column of row i of the permuted lower triangle (``first[i] <= i``).
    zero : (k,) int64 ndarray
        Flat indices (row-major, into the n × n Hessian) that must be exactly zero for
        the matrix to lie in this envelope (empty: it always does).
    cost : float
        Multiply-adds of the factorization, Σ w_i² / 2 over the rows' widths.
    """

    perm: np.ndarray
    first: np.ndarray
    zero: np.ndarray
    cost: float

    @property
    def band(self) -> int:
        """The widest row less one: LAPACK's KD."""
        return int((np.arange(len(self.first)) - self.first).max()) if len(self.first) else 0

    def holds(self, H: np.ndarray) -> bool:
        """Whether every entry of ``H`` outside this envelope is zero."""
        return not len(self.zero) or not H.reshape(-1)[self.zero].any()


def _envelope(n: int, r: np.ndarray, c: np.ndarray, order: np.ndarray) -> tuple[np.ndarray, float]:
    pos = np.empty(n, np.int64)
    pos[order] = np.arange(n)
    i, j = pos[r], pos[c]
    row, col = np.maximum(i, j), np.minimum(i, j)
    first = np.arange(n, dtype=np.int64)
    np.minimum.at(first, row, col)
    w = (np.arange(n) - first + 1).astype(float)
    return first, float((w * w).sum() / 2)


def reverse_cuthill_mckee(n: int, r: np.ndarray, c: np.ndarray) -> np.ndarray:
    """The reverse Cuthill–McKee order of the graph with edges (r, c): breadth first
    from a low-degree vertex of each component, neighbours by increasing degree."""
    off = r != c
    a = np.concatenate([r[off], c[off]])
    b = np.concatenate([c[off], r[off]])
    keys = unique(a * n + b)
    a, b = keys // n, keys % n
    degree = np.bincount(a, minlength=n)
    # each vertex's neighbours by increasing degree (then index)
    order_ = np.lexsort((b, degree[b], a))
    a, b = a[order_], b[order_]
    starts = np.concatenate([[0], np.cumsum(degree)])
    nbrs = [b[starts[v]:starts[v + 1]].tolist() for v in range(n)]
    degree = degree.tolist()
    seen = [False] * n
    order: list[int] = []

    def bfs(start: int) -> list[int]:
        out, queue = [start], deque([start])
        mark = {start}
        while queue:
            v = queue.popleft()
            for u in nbrs[v]:
                if u not in mark:
                    mark.add(u)
                    out.append(u)
                    queue.append(u)
        return out
    for v in sorted(range(n), key=lambda v: (degree[v], v)):
        if seen[v]:
            continue
        level = bfs(v)
        level = bfs(level[-1])             # from the far end: a pseudo-peripheral start
        for u in level:
            seen[u] = True
        order += level
    return np.array(order[::-1], np.int64)


def _profile(n: int, r: np.ndarray, c: np.ndarray, zero: np.ndarray) -> Profile:
    """The cheaper of the given order and its reverse Cuthill–McKee order (narrower
    than the families' numbering by about a third on long arms, and the 3D plates'
    coordinates, numbered after every module's, in among their neighbours)."""
    natural = np.arange(n, dtype=np.int64)
    first, cost = _envelope(n, r, c, natural)
    best = (natural, first, cost)
    if cost > 0 and len(r):
        rcm = reverse_cuthill_mckee(n, r, c)
        f2, c2 = _envelope(n, r, c, rcm)
        if c2 < 0.9 * cost:
            best = (rcm, f2, c2)
    return Profile(best[0], best[1], zero, best[2])


class Envelope:
    """The profiles of one Hessian pattern, tried in order (see the module docstring).

    Parameters
    ----------
    n : int
    blocks : sequence of (k,) int arrays
        Each piece's coordinates (its Hessian block is every pair of them).
    """

    def __init__(self, n: int, blocks):
        self.n = n
        self._bands: dict[object, tuple] = {}
        if n < ENVELOPE_MIN:
            self.profiles: tuple[Profile, ...] = ()
            return
        blocks = [unique(np.asarray(b, np.int64)) for b in blocks if len(b)]
        wide = [b for b in blocks if b[-1] - b[0] > WIDE_SPAN * n]
        narrow = [b for b in blocks if b[-1] - b[0] <= WIDE_SPAN * n]
        full_r, full_c = _pairs(blocks)
        dense = n ** 3 / 6.0
        profiles: list[Profile] = []
        if wide and narrow:
            nr, nc = _pairs(narrow)
            p = _profile(n, nr, nc, np.zeros(0, np.int64))
            # the wide pieces' entries this envelope leaves out: zero where it is used
            pos = np.empty(n, np.int64)
            pos[p.perm] = np.arange(n)
            i, j = pos[full_r], pos[full_c]
            out = np.minimum(i, j) < p.first[np.maximum(i, j)]
            zero = unique(full_r[out] * n + full_c[out])
            profiles.append(Profile(p.perm, p.first, zero, p.cost))
        full = _profile(n, full_r, full_c, np.zeros(0, np.int64))
        if not profiles or full.cost < profiles[0].cost:
            profiles = [full]
        else:
            profiles.append(full)
        #: the profiles that pay (cheaper than DENSE_SHARE of the dense factorization)
        self.profiles = tuple(p for p in profiles if p.cost <= DENSE_SHARE * dense)

    def choose(self, H: np.ndarray) -> Profile | None:
        """The first profile that holds ``H``, or None (the dense factorization)."""
        for p in self.profiles:
            if p.holds(H):
                return p
        return None

    # ---------------------------------------------------------------- the Python side
    def _band_of(self, k: int) -> tuple:
        """Profile k's band storage: LAPACK's lower band AB ((kd + 1) × n, column
        major) as the flat indices each envelope entry goes to and comes from."""
        got = self._bands.get(k)
        if got is None:
            p, n = self.profiles[k], self.n
            kd = p.band
            rows = np.repeat(np.arange(n), np.arange(n) - p.first + 1)
            cols = np.concatenate([np.arange(f, i + 1) for i, f in enumerate(p.first.tolist())])
            src = p.perm[rows] * n + p.perm[cols]
            dst = (rows - cols) + cols * (kd + 1)
            diag = np.arange(n) * (kd + 1)
            got = self._bands[k] = (kd, src, dst, diag)
        return got

    def _band(self, A: np.ndarray, k: int) -> tuple[int, np.ndarray, np.ndarray]:
        """(kd, profile k's band of ``A`` in LAPACK's lower band storage, its diagonal's
        flat indices)."""
        kd, src, dst, diag = self._band_of(k)
        AB = np.zeros((kd + 1) * self.n)
        AB[dst] = A.reshape(-1)[src]
        return kd, AB, diag

    def factor(self, A: np.ndarray, shift: float = 0.0, profile: Profile | None = None):
        """The Cholesky factor of P (A − shift·I) Pᵀ in LAPACK's band storage, as
        (profile index, kd, AB), or None where it fails (not positive definite, a
        non-finite pivot) or no profile holds ``A``."""
        if _PBTRF is None:
            return None
        p = self.choose(A) if profile is None else profile
        if p is None:
            return None
        k = self.profiles.index(p)
        kd, AB, diag = self._band(A, k)
        n = self.n
        if shift:
            AB[diag] -= shift
        fn, int_t = _PBTRF
        nn, kk, ld, info = int_t(n), int_t(kd), int_t(kd + 1), int_t(0)
        fn(b"L", ctypes.byref(nn), ctypes.byref(kk), AB.ctypes.data, ctypes.byref(ld),
           ctypes.byref(info), 1)
        if info.value != 0 or not np.isfinite(AB[diag]).all():
            return None
        return k, kd, AB

    def solve(self, A: np.ndarray, b: np.ndarray, profile: Profile | None = None) -> np.ndarray | None:
        """A⁻¹ b by the envelope's Cholesky factorization (by ``profile``, or the first
        that holds A), or None (A not positive definite in it, or no profile holds A)."""
        return self._solve_factored(self.factor(A, 0.0, profile), b)

    def _solve_factored(self, f, b: np.ndarray) -> np.ndarray | None:
        """x with P A Pᵀ (P x) = P b from :meth:`factor`'s answer ``f`` (None: None)."""
        if f is None or _PBTRS is None:
            return None
        k, kd, AB = f
        perm = self.profiles[k].perm
        x = np.array(b, float)[perm]
        fn, int_t = _PBTRS
        nn, kk, one, ld, info = int_t(self.n), int_t(kd), int_t(1), int_t(kd + 1), int_t(0)
        fn(b"L", ctypes.byref(nn), ctypes.byref(kk), ctypes.byref(one), AB.ctypes.data, ctypes.byref(ld),
           x.ctypes.data, ctypes.byref(nn), ctypes.byref(info), 1)
        if info.value != 0:
            return None
        out = np.empty_like(x)
        out[perm] = x
        return out

    def _general_band_of(self, k: int) -> tuple:
        """Profile k's band as LAPACK's general band storage for ``dgbsv`` (kl = ku = kd,
        (3 kd + 1) x n, column major): each envelope entry and its mirror, as the flat
        indices they go to and come from (native.c's ``band_lu`` stores the same)."""
        key = ("general", k)
        got = self._bands.get(key)
        if got is None:
            p, n = self.profiles[k], self.n
            kd = p.band
            ld = 3 * kd + 1
            rows = np.repeat(np.arange(n), np.arange(n) - p.first + 1)
            cols = np.concatenate([np.arange(f, i + 1) for i, f in enumerate(p.first.tolist())])
            src = np.concatenate([p.perm[rows] * n + p.perm[cols], p.perm[cols] * n + p.perm[rows]])
            dst = np.concatenate([2 * kd + rows - cols + cols * ld, 2 * kd + cols - rows + rows * ld])
            got = self._bands[key] = (kd, ld, src, dst)
        return got

    def lu_solve(self, A: np.ndarray, b: np.ndarray, profile: Profile) -> np.ndarray | None:
        """A⁻¹ b by LAPACK's band LU with partial pivoting (``dgbsv``) on ``profile``'s
        band, which holds ``A`` (symmetric, indefinite: where the Cholesky fails): the
        dense LU's solution in n·kd² work instead of n³.  None without LAPACK's ``dgbsv``
        (the caller solves densely); raises ``numpy.linalg.LinAlgError`` where ``A`` is
        singular (a pivot exactly zero), as the dense solve does."""
        if _GBSV is None:
            return None
        k = self.profiles.index(profile)
        kd, ld, src, dst = self._general_band_of(k)
        n, perm = self.n, profile.perm
        AB = np.zeros(ld * n)
        AB[dst] = A.reshape(-1)[src]
        x = np.array(b, float)[perm]
        fn, int_t = _GBSV
        ipiv = np.zeros(n, np.int64 if int_t is ctypes.c_int64 else np.int32)
        nn, kk, one, ldab, info = int_t(n), int_t(kd), int_t(1), int_t(ld), int_t(0)
        fn(ctypes.byref(nn), ctypes.byref(kk), ctypes.byref(kk), ctypes.byref(one), AB.ctypes.data,
           ctypes.byref(ldab), ipiv.ctypes.data, x.ctypes.data, ctypes.byref(nn), ctypes.byref(info), 1)
        if info.value != 0:
            raise np.linalg.LinAlgError("singular matrix")
        out = np.empty_like(x)
        out[perm] = x
        return out

    def eigenvalues(self, A: np.ndarray, profile: Profile) -> np.ndarray | None:
        """The eigenvalues of ``A`` (ascending) from its band in ``profile`` (LAPACK's
        ``dsbev``, values only: n·b² work against the dense n³), or None (no LAPACK)."""
        if _SBEV is None:
            return None
        kd, AB, _ = self._band(A, self.profiles.index(profile))
        n = self.n
        w, z, work = np.zeros(n), np.zeros(1), np.zeros(max(1, 3 * n - 2))
        fn, int_t = _SBEV
        nn, kk, ld, one, info = int_t(n), int_t(kd), int_t(kd + 1), int_t(1), int_t(0)
        fn(b"N", b"L", ctypes.byref(nn), ctypes.byref(kk), AB.ctypes.data, ctypes.byref(ld),
           w.ctypes.data, z.ctypes.data, ctypes.byref(one), work.ctypes.data, ctypes.byref(info),
           1, 1)
        return w if info.value == 0 else None

    def shifted_solve(self, A: np.ndarray, b: np.ndarray, profile: Profile,
                      relative: float) -> np.ndarray | None:
        """(A + σ·I)⁻¹ b with σ = max(0, −λ_min) + ``relative``·max(1, max|λ|), the shift
        that makes an indefinite A positive definite (Newton's downhill direction), by the
        envelope's eigenvalues and Cholesky factor; the same vector as the dense
        eigendecomposition's Σ vᵢ (vᵢ·b) / (λᵢ + σ), in n·b² work instead of n³.  None
        where a factorization fails (the caller goes dense)."""
        w = self.eigenvalues(A, profile)
        if w is None or not np.isfinite(w).all():
            return None
        shift = max(0.0, -float(w[0])) + relative * max(1.0, float(np.abs(w).max()))
        return self._solve_factored(self.factor(A, -shift, profile), b)

    def positive_definite(self, Hs: np.ndarray, eps: float) -> bool | None:
        """Whether Hs − eps·I has a Cholesky factor in the envelope; None where no
        profile holds Hs (the caller factorizes it densely)."""
        p = self.choose(Hs) if _PBTRF is not None else None
        if p is None:
            return None
        return self.factor(Hs, eps, p) is not None


def _pairs(blocks) -> tuple[np.ndarray, np.ndarray]:
    """Every (row, col) of the blocks' union, each once."""
    if not blocks:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    n_max = int(max(b.max() for b in blocks)) + 1
    keys = unique(np.concatenate([(np.repeat(b, len(b)) * n_max + np.tile(b, len(b))) for b in blocks]))
    return keys // n_max, keys % n_max


__all__ = ["Envelope", "Profile", "reverse_cuthill_mckee", "DENSE_SHARE", "ENVELOPE_MIN", "WIDE_SPAN"]
