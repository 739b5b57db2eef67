"""Frequency response of MIMO state-space models at many frequencies, fast and checked.

H(s) = C (s I - A)^-1 B + D. A direct LU solve costs n^3 per frequency, a Hessenberg
or Schur solve n^2 per frequency and column; a modal sum costs n per frequency and
channel, and all frequencies at once are one matrix product. The plain modal sum of a
suspension is not accurate, though: an eigenvector solver is accurate to eps |A|, and
A holds stiff wires or high-gain damping loops beside pendulum modes at 1 rad/s
(quad2005_local's damping loops, with an eigenvector basis of condition 7e3: 2e-6
per channel). Suspensions also have repeated modes with no eigenvector basis at all:
the double stage's twelve identical geophone calibrations and blends are Jordan chains.

So the modal form used here is built in three steps:

1. Block diagonalization (Bavely and Stewart, 1979): the real Schur form of the
   balanced A, its blocks decoupled one by one by Sylvester equations whose solution
   stays below DECOUPLING; a block that cannot be decoupled takes the eigenvalue of
   the rest nearest its own mean and tries again (nearest any of its own chains
   every slow mode of bsc_reference into one cluster of 166). A = V T V^-1 with T block diagonal: 1 x 1
   real poles, 2 x 2 conjugate pairs, and clusters (near-repeated or defective modes).
2. One Newton step on that decomposition, with the residual E = A V - V T in extended
   precision (numpy's longdouble): K = V^-1 E is the part of A the decomposition
   missed. Its blocks join T; between blocks k and l it is removed by P_kl, the
   solution of T_k P - P T_l = -K_kl, by V -> V (I + P). Blocks whose P is not small
   (above COUPLED: repeated modes of separate loops, whose eigenvectors are any basis
   of their common space) stay coupled, as one cluster.
3. H(s) = D + sum r_k w_k(s) for a chunk of frequencies, with every residue r_k real:
   a real pole's own, a pair's real and imaginary parts (weights 1 / (s - p) +
   1 / (s - conj p) and i (1 / (s - p) - 1 / (s - conj p))); so the product is two
   real products, half the work of a complex one. A cluster of up to SMALL_CLUSTER
   modes is summed over its own modes where their eigenvectors are a basis (condition
   up to PAIR_CONDITION, refined by a Newton step of their own below COUPLED), else
   by C_i B_j with its real block's resolvent entries as weights. A larger cluster
   adds C_c (s I - T_c)^-1 B_c, by LU solves of its block.

Against refined LU solves at all 2000 frequencies (0.01-1000 Hz), per channel:
quad2005_local with every signal (102 states, 99 x 78) 3.5e-13 (its block of 7 modes
by its resolvent 3.7e-13, by the triangle of its real Schur form 3e-11, by its
unrefined modes 5e-11), where the same form without the Newton step is 2e-6; the
double stage (clusters of 72 and 36 modes) 1.2e-10; the damped quad 5e-15;
bsc_reference (302 states, V of condition 5e7) 8e-11 at the probes. What no
decomposition of this kind survives is a cluster whose part is far larger than the
response it sums to (seen on bsc_reference with DECOUPLING = 100: a cluster of 256
modes whose part reaches 2.4e9, and probes 0.56 to 1.0 off per channel); the check
below finds it and sends the decade to the Schur form.

The result is checked against direct solves at probe frequencies (spread evenly in
each decade, and nearest the least damped poles, where errors are worst), channel by
channel relative to the channel's largest value. A decade that misses the tolerance
is solved on the complex Schur form of A: triangular solves for all its frequencies
at once (blocked back substitution, BLAS-3 between blocks) and one step of iterative
refinement, checked the same way, and solved by LU only if it misses again. With few
inputs or outputs (a transfer function, a loop gain, a noise budget's target) of a
model of SCHUR_FIRST states or more, the Schur path comes first: n^2 per frequency
and column, and no decomposition of n^3 with extended-precision products.

The reference is a refined LU solve: unrefined, LU is itself 5e-5 off per channel on
bsc_reference's closed loop (against solves refined in extended precision), and
3e-10 at its test mass's pendulum mode (against a 40-digit solve).

The work is shared among as many threads as the BLAS library has (threadpoolctl),
each calling BLAS in one thread: the frequencies in tasks of TASK, and the reference
solves at the probes in one task that runs while the calling thread builds the modal
form (numpy's batched solve, which loops in C without the GIL). On quad2005_local
from its drives to its motions and readouts (102 states, 63 x 48, 2000 frequencies,
two threads) that is 0.076 s: the Schur form 3 ms, the modal form 14 ms beside 30 ms
of probe solves (both slower side by side than alone: 13 and 23 ms), then the
frequencies, whose real products (1.25e9 multiply-adds, 2.9 ms per task of 128 in
one thread) are half their time and writing the 97 MB answer most of the rest.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np
import scipy.linalg
from scipy.linalg.lapack import dtrexc, dtrsyl, zgetrf, zgetrs
from scipy.sparse.csgraph import connected_components
from threadpoolctl import ThreadpoolController

PROBES = 4        # evenly spread probe frequencies per decade, beside as many at the poles
FEW = 8           # at most this many inputs or outputs ...
SCHUR_FIRST = 100  # ... and this many states or more: triangular solves on the Schur form first
BLOCK = 32        # rows of the blocked back substitution
HELD = 2 ** 23    # complex numbers of a path's solutions (or matrices) held at once per thread (128 MB)
EXTENDED_WORK = 4e5   # n^2 r up to which a direct solve refines in extended precision
DECOUPLING = 1e3  # largest Sylvester solution accepted when two blocks are decoupled
COUPLED = 1e-5    # a Newton step's correction above this keeps blocks one cluster (and a small one off its modes)
PAIR_CONDITION = 1e3  # a small cluster whose eigenvector basis is worse keeps its resolvent
SCALE_SAMPLE = 4   # a channel's largest value is sought at every 4th frequency (and at the poles)
SMALL_CLUSTER = 8  # clusters up to this size enter the matrix product by their modes or resolvent's entries
TASK = 128        # frequencies per thread's task, and per matrix product of the modal form
PRODUCT = 2 ** 20  # numbers of the modal form's matrix product held at once per thread (8 MB)
WORK_PER_THREAD = 2e7  # F n (n + p m) up to which one thread does all (a thread costs 0.5 ms to start)


@dataclasses.dataclass(frozen=True)
class ResponseReport:
    """How a response was computed: the paths used, joined by '+' ('modal', 'schur',
    'direct', 'modal+schur', ...) or 'static'; the worst per-channel error the probes
    found in what was kept (relative to each channel's largest value); the condition
    number (1-norm) of the block-diagonalizing basis V; the size of the largest cluster (modes
    kept together as one block); the number of decades checked, of those solved
    directly, and of those solved on the Schur form; the threads it was computed in."""

    method: str
    checked_error: float
    basis_condition: float
    largest_cluster: int = 0
    bands: int = 0
    direct_bands: int = 0
    schur_bands: int = 0
    threads: int = 1


def frequency_response(a, b, c, d, freqs_hz, *, tolerance: float = 2e-10,
                       method: str = "auto", report: bool = False):
    """Complex response H[f, output, input] at ``freqs_hz`` (Hz).

    ``method``:

    - 'auto': with few inputs or outputs (at most FEW) of a large model (SCHUR_FIRST
      states or more), triangular solves on the Schur form, checked per channel at
      probe frequencies against LU solves refined in extended precision; otherwise
      the refined block-modal form, checked per channel at probes in every decade
      against LU solves refined in double, the decades that miss ``tolerance``
      solved on the Schur form (checked the same way), and what still misses solved
      directly;
    - 'modal', 'schur': that path alone, unchecked;
    - 'direct': an LU solve per frequency with one step of iterative refinement (the
      reference: a plain LU solve is 5e-5 off per channel on bsc_reference's closed
      loop, refined it is 3e-12, against solves refined in extended precision).

    ``tolerance`` is per channel, relative to the channel's largest value over the
    requested frequencies, at the probes. The probes are a sample: between them the
    error was up to 2.1x what they found (bsc_reference, the double stage), so the
    default asks 5x less than the 1e-9 the workbench promises. With ``report=True`` returns (H, ResponseReport).

    The work is shared by as many threads as the BLAS library had when called
    (threadpoolctl), each calling BLAS in one thread, where it is large enough to pay
    for them (WORK_PER_THREAD)."""
    a, b, c, d = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (a, b, c, d))
    freqs_hz = np.asarray(freqs_hz, dtype=float).ravel()
    s = 2j * np.pi * freqs_hz
    if method not in ("auto", "modal", "schur", "direct"):
        raise ValueError(f"unknown method {method!r}: 'auto', 'modal', 'schur' or 'direct'")
    if a.shape[0] == 0:
        h = np.broadcast_to(d, (len(s),) + d.shape).astype(complex)
        return (h, ResponseReport("static", 0.0, 1.0)) if report else h
    # Small BLAS calls wait for the pool's threads to wake (measured: 4 ms per 60 x 60
    # product, 30 us in one thread), so BLAS runs in one thread and the frequencies
    # are shared among threads of our own.
    controller = blas_controller()
    available = max([info["num_threads"] for info in controller.info() if info["user_api"] == "blas"], default=1)
    work = len(s) * a.shape[0] * (a.shape[0] + d.size)
    workers = int(min(available, max(1, work // WORK_PER_THREAD)))
    with controller.limit(limits=1, user_api="blas"), \
            (ThreadPoolExecutor(workers) if workers > 1 else contextlib.nullcontext()) as pool:
        h, info = _respond(a, b, c, d, freqs_hz, s, tolerance, method, _Threads(pool, workers))
    return (h, dataclasses.replace(info, threads=workers)) if report else h


@functools.cache
def blas_controller() -> ThreadpoolController:
    """The BLAS libraries this process has loaded, found once: the search reads every
    loaded library's symbols (2 ms, measured: a tenth of a diagnosis on the Stanford
    platform went to it), while their thread counts are read and set live."""
    return ThreadpoolController()


class _Threads:
    """The threads a response is computed in: ``count`` of them in ``pool``, or the
    calling thread alone (pool None). The pool's threads keep the caller's handling
    of floating-point errors (np.errstate is per thread): a frequency at a pole
    divides by zero wherever it is computed."""

    def __init__(self, pool: ThreadPoolExecutor | None, count: int):
        self.pool, self.count, self.errors = pool, count, np.geterr()

    def _as_caller(self, fn):
        def run(*args):
            with np.errstate(**self.errors):
                return fn(*args)
        return run

    def map(self, fn, items) -> list:
        return list(self.pool.map(self._as_caller(fn), items)) if self.pool is not None else [fn(i) for i in items]

    def submit(self, fn, *args) -> Future:
        """fn(*args) started in a thread of the pool, or computed at once without one."""
        if self.pool is not None:
            return self.pool.submit(self._as_caller(fn), *args)
        done = Future()
        done.set_result(fn(*args))
        return done


def _respond(a, b, c, d, freqs_hz, s, tolerance, method, threads: _Threads):
    """The response and its report, by ``method`` (see frequency_response), the
    frequencies shared among ``threads``."""
    if method == "direct":
        return _evaluate(_Direct(a, b, c, d), s, threads)[0], ResponseReport("direct", 0.0, np.nan)
    bands = _decades(freqs_hz)
    few = min(b.shape[1], c.shape[0]) <= FEW and a.shape[0] >= SCHUR_FIRST
    if method == "schur" or (method == "auto" and few):
        form = _SchurForm(a, b, c, d)
        if method == "schur":
            return _evaluate(form, s, threads)[0], ResponseReport("schur", np.nan, 1.0)
        probes = _Probes(a, b, c, d, s, [np.arange(len(s))], form.poles, len(bands) * PROBES, extended=True,
                         threads=threads)
        h, scale = _evaluate(form, s, threads, _sample(s, form.poles))
        error = probes.errors(h, scale)[0]
        if error > tolerance:
            return _evaluate(_Direct(a, b, c, d), s, threads)[0], ResponseReport("direct", 0.0, np.nan, 0, 1, 1)
        return h, ResponseReport("schur", error, 1.0, 0, 1, 0, 1)
    schur = _RealSchur.of(a, b, c)
    if method == "modal":
        form = _ModalForm(schur, d)
        return _evaluate(form, s, threads)[0], ResponseReport("modal", np.nan, form.condition, form.largest_cluster)
    # the reference solves at the probes run beside the form's construction
    probes = _Probes(a, b, c, d, s, bands, schur.poles, PROBES, extended=False, threads=threads)
    form = _ModalForm(schur, d)
    sample = _sample(s, form.poles)
    h, scale = _evaluate(form, s, threads, sample)
    errors = probes.errors(h, scale)
    missed = [k for k, error in enumerate(errors) if error > tolerance]
    worst = max([error for k, error in enumerate(errors) if k not in missed], default=0.0)
    n_schur = n_direct = 0
    if missed:
        # the probes are the same frequencies, so their reference solves serve again
        _replace(h, bands, missed, _SchurForm(a, b, c, d), s, threads)
        scale = _channel_scale(h, sample)
        errors = probes.errors(h, scale)
        direct = [k for k in missed if errors[k] > tolerance]
        n_schur, n_direct = len(missed) - len(direct), len(direct)
        worst = max([worst] + [errors[k] for k in missed if k not in direct])
        if direct:
            _replace(h, bands, direct, _Direct(a, b, c, d), s, threads)
    parts = [name for name, count in (("modal", len(bands) - len(missed)), ("schur", n_schur),
                                      ("direct", n_direct)) if count]
    return h, ResponseReport("+".join(parts), worst, form.condition, form.largest_cluster,
                             len(bands), n_direct, n_schur)


def _evaluate(form, s: np.ndarray, threads: _Threads, sample: np.ndarray | None = None):
    """``form``'s H at every s, in tasks of form.task_size frequencies shared among
    ``threads``; with each channel's largest magnitude over the
    frequencies ``sample`` (indices), taken from each task's part while it is fresh
    (zeros without a sample)."""
    out = np.empty((len(s),) + form.shape, dtype=complex)
    in_sample = np.zeros(len(s), dtype=bool)
    if sample is not None:
        in_sample[sample] = True
    size = form.task_size(len(s), threads.count)

    def part(start: int) -> np.ndarray:
        stop = min(start + size, len(s))
        form.fill(s[start:stop], out[start:stop])
        return _channel_scale(out[start:stop], np.flatnonzero(in_sample[start:stop]))

    scales = threads.map(part, range(0, len(s), size))
    return out, np.max(scales, axis=0) if scales else np.zeros(form.shape)


def _replace(h: np.ndarray, bands, which, form, s, threads) -> None:
    """The decades ``which`` (indices into ``bands``) of h computed again by ``form``."""
    index = np.concatenate([bands[k] for k in which])
    h[index] = _evaluate(form, s[index], threads)[0]


def _channel_scale(h: np.ndarray, sample: np.ndarray) -> np.ndarray:
    """Each channel's largest magnitude over the frequencies ``sample`` (indices), in
    chunks of frequencies (no temporary as large as h); a frequency at a pole, where
    H is not finite, is no channel's scale, and is passed over."""
    squared = _largest_squared(h, sample, finite=False)
    if not np.all(np.isfinite(squared)):
        squared = _largest_squared(h, sample, finite=True)
    return np.sqrt(squared)


def _largest_squared(h: np.ndarray, sample: np.ndarray, finite: bool) -> np.ndarray:
    squared = np.zeros(h.shape[1:])
    for start in range(0, len(sample), 16):      # 16 frequencies: the temporaries stay in cache
        part = h[sample[start:start + 16]]
        part = part.real ** 2 + part.imag ** 2
        np.maximum(squared, np.max(np.where(np.isfinite(part), part, 0.0) if finite else part, axis=0),
                   out=squared)
    return squared


def _sample(s: np.ndarray, poles: np.ndarray, every: int = SCALE_SAMPLE) -> np.ndarray:
    """The frequencies a channel's largest value is taken over: every ``every``-th, and
    the two beside each pole's frequency, where a lightly damped peak is. A largest
    value found so is at most the true one, so the per-channel errors judged against
    it are at least the true ones: the check can only be stricter. (A full pass over
    H cost 0.05 s of 0.33 s on quad2005_local with every signal.)"""
    order = np.argsort(np.abs(s))          # the frequencies need not be sorted
    above = np.searchsorted(np.abs(s)[order], np.abs(poles))
    beside = np.concatenate([above - 1, above])
    return np.union1d(np.arange(0, len(s), every), order[beside[(beside >= 0) & (beside < len(s))]])


def _balanced(a, b, c):
    _, (scale, _) = scipy.linalg.matrix_balance(a, permute=False, separate=True)
    return a / scale[:, None] * scale[None, :], b / scale[:, None], c * scale[None, :]


def _direct(a, b, c, d, s, extended: bool | None = None):
    """Refined LU solves at s, in the calling thread, BLAS in one thread (see _Direct)."""
    with blas_controller().limit(limits=1, user_api="blas"):
        return _evaluate(_Direct(a, b, c, d, extended), s, _Threads(None, 1))[0]


class _Direct:
    """LU solves, one per frequency, on the side with fewer columns, refined: with the
    residual in extended precision (numpy's longdouble, 64-bit mantissa on x86; up to
    three steps, until the correction is at rounding level) where that is cheap
    (n^2 r <= EXTENDED_WORK) or asked for, else one step in double. Double refinement
    is enough for the suspensions (3e-12 per channel on bsc_reference's closed loop,
    where an unrefined LU is 5e-5 off); a lightly damped system in a random Gaussian
    basis (60 states) needs the extended residual (2e-11, where double refinement
    stays at 1e-7). A frequency at a pole (a singular s I - A) gives NaN.

    ``beside``: the probes' solves, which run beside the modal form's construction:
    refined in double by numpy's batched solve, which loops in C without the GIL but
    factors each matrix twice (quad2005_local's 24 probes: 24 ms alone where one LU
    each takes 18 ms, but 29 ms for form and probes side by side where the Python loop
    over LU factors takes 34). Elsewhere each matrix is factored once (at 302 states
    the batched solves took 1.8x as long)."""

    def __init__(self, a, b, c, d, extended: bool | None = None, beside: bool = False):
        self.shape = d.shape
        self.transposed = b.shape[1] > c.shape[0]
        if self.transposed:
            a, b, c, d = a.T, c.T, b.T, d.T
        self.a, self.b, self.c = _balanced(a, b, c)
        self.d = d
        n = a.shape[0]
        self.extended = n * n * b.shape[1] <= EXTENDED_WORK if extended is None else extended
        self.beside = beside and not self.extended

    @staticmethod
    def task_size(count: int, threads: int) -> int:
        return TASK

    def fill(self, s: np.ndarray, out: np.ndarray) -> None:
        """H at ``s`` (rad/s, complex) into ``out`` (frequency, output, input)."""
        a, b, c, d = self.a, self.b, self.c, self.d
        target = out.transpose(0, 2, 1) if self.transposed else out
        n = len(a)
        if self.beside:
            step = max(1, HELD // (n * n))
            for start in range(0, len(s), step):
                m = s[start:start + step, None, None] * np.eye(n) - a
                target[start:start + step] = c @ _refined_solves(m, np.broadcast_to(b, (len(m),) + b.shape)) + d
            return
        given = b.astype(complex)
        if self.extended:
            a_long, b_long, c_long = a.astype(np.longdouble), b.astype(np.clongdouble), c.astype(np.longdouble)
        for k, sk in enumerate(s):
            m = sk * np.eye(n) - a
            lu, pivots, info = zgetrf(m)
            if info > 0:                     # s at a pole
                target[k] = np.nan
                continue
            x = zgetrs(lu, pivots, given)[0]
            if not self.extended:
                target[k] = c @ (x + zgetrs(lu, pivots, given - m @ x)[0]) + d
                continue
            xl = x.astype(np.clongdouble)    # refined until the correction is at rounding level
            for _ in range(3):
                residual = (b_long - (np.clongdouble(sk) * xl - a_long @ xl)).astype(complex)
                step = zgetrs(lu, pivots, residual)[0]
                xl = xl + step
                if np.max(np.abs(step)) <= 1e-17 * np.max(np.abs(xl)):
                    break
            target[k] = (c_long @ xl).astype(complex) + d    # C x cancels too


def _refined_solves(m: np.ndarray, b: np.ndarray) -> np.ndarray:
    """m^-1 b for a stack of matrices, refined by one step; NaN where a matrix is
    singular (a frequency at a pole, such as 0 Hz with a free mass or an integrator),
    found by halving the stack, since numpy's batched solve refuses the whole of it."""
    try:
        x = np.linalg.solve(m, b)
        return x + np.linalg.solve(m, b - m @ x)
    except np.linalg.LinAlgError:
        if len(m) == 1:
            return np.full(b.shape, np.nan, dtype=complex)
        half = len(m) // 2
        return np.concatenate([_refined_solves(m[:half], b[:half]), _refined_solves(m[half:], b[half:])])


class _SchurForm:
    """H = C (s I - A)^-1 B + D from A = Z T Z^H (complex Schur, backward stable, of the
    balanced A): one blocked back substitution of the triangular (s I - T) for every
    frequency at once, on the side with fewer columns (the transpose's, reversed, is
    upper triangular too), n^2 r / 2 per frequency where an LU solve costs n^3 / 3,
    then one step of iterative refinement on the original system's residual. On the
    plant of bsc_reference's global loop (286 states, 3 drives to one readout) this is
    7e-15 per channel against solves refined in extended precision, where the
    unrefined Schur solve is 9e-10 off and a plain LU 6e-13."""

    def __init__(self, a, b, c, d):
        a_bal, b_bal, c_bal = _balanced(a, b, c)
        t, z = scipy.linalg.schur(a_bal, output="complex", check_finite=False)
        self.poles, self.d, self.shape = np.diag(t), d, (c.shape[0], b.shape[1])
        self.right = b.shape[1] <= c.shape[0]
        if self.right:       # X = (s I - A)^-1 B, H = C X
            self.tri, self.basis, self.system, self.given, self.outer = t, z, a_bal, b_bal, c_bal
        else:                # W = (s I - A)^-T C^T, H^T = B^T W
            self.tri, self.basis, self.system, self.given, self.outer = \
                t.T[::-1, ::-1], z.conj()[:, ::-1], a_bal.T, c_bal.T, b_bal.T
        self.given_schur = self.basis.conj().T @ self.given      # the same at every frequency

    def task_size(self, count: int, threads: int) -> int:
        """An equal share for each thread: each task's back substitution is a Python
        loop over the states, whose cost does not shrink with the task."""
        return max(1, -(-count // threads))

    def fill(self, s: np.ndarray, out: np.ndarray) -> None:
        """H at ``s`` (rad/s, complex) into ``out`` (frequency, output, input)."""
        n, r = self.given.shape
        step = max(1, HELD // (n * r))
        for start in range(0, len(s), step):
            part = s[start:start + step]

            def solve(rhs):      # (n, F, r) in Schur coordinates -> (n, F r) in the model's
                return self.basis @ _upper_solves(self.tri, rhs, part).reshape(n, -1)

            x = solve(np.repeat(self.given_schur[:, None, :], len(part), axis=1))
            shaped = (n, len(part), r)
            residual = self.given[:, None, :] - (part[None, :, None] * x.reshape(shaped)
                                                 - (self.system @ x).reshape(shaped))
            x += solve((self.basis.conj().T @ residual.reshape(n, -1)).reshape(shaped))
            y = (self.outer @ x).reshape(self.outer.shape[0], len(part), r)
            out[start:start + step] = np.transpose(y, (1, 0, 2) if self.right else (1, 2, 0)) + self.d


def _upper_solves(t, rhs, s):
    """X[:, f] = (s_f I - T)^-1 rhs[:, f] for upper triangular T, every frequency f at
    once (rhs: n x F x r, complex, overwritten: it is the caller's scratch): back
    substitution by blocks of rows, the rows above each block updated by one GEMM."""
    n = rhs.shape[0]
    x = rhs
    flat = x.reshape(n, -1)
    for end in range(n, 0, -BLOCK):
        begin = max(0, end - BLOCK)
        for k in range(end - 1, begin - 1, -1):
            if k + 1 < end:      # (s I - T)_kj = -T_kj above the diagonal
                x[k] += np.tensordot(t[k, k + 1:end], x[k + 1:end], axes=(0, 0))
            x[k] /= (s - t[k, k])[:, None]
        if begin:
            flat[:begin] += t[:begin, begin:end] @ flat[begin:end]
    return x


def _probes(s: np.ndarray, poles: np.ndarray, count: int) -> np.ndarray:
    """Indices of probe frequencies: ``count`` spread evenly in log frequency, and as
    many nearest the least damped poles inside the range."""
    probes = set(np.linspace(0, len(s) - 1, min(len(s), count)).astype(int))
    inside = poles[(np.abs(poles) >= np.abs(s).min() / 2) & (np.abs(poles) <= np.abs(s).max() * 2)]
    if len(inside):
        near = np.argmin(np.abs(s[:, None] - 1j * np.abs(inside)[None, :]), axis=0)
        damping = np.abs(inside.real) / np.maximum(np.abs(inside), 1e-300)
        probes.update(near[np.argsort(damping)[:count]].tolist())
    return np.array(sorted(probes))


def _decades(freqs_hz: np.ndarray) -> list[np.ndarray]:
    """The indices of the requested frequencies, one array per decade of their range."""
    mag = np.abs(freqs_hz)
    positive = mag[mag > 0]
    if len(positive) == 0:
        return [np.arange(len(mag))]
    logs = np.log10(np.maximum(mag, positive.min()))
    lo, hi = logs.min(), logs.max()
    count = max(1, int(np.ceil(hi - lo - 1e-9)))
    edges = np.linspace(lo, hi, count + 1)
    which = np.clip(np.searchsorted(edges, logs, side="right") - 1, 0, count - 1)
    return [np.flatnonzero(which == k) for k in range(count) if np.any(which == k)]


@dataclasses.dataclass(frozen=True)
class _RealSchur:
    """The balanced A, B, C and A's real Schur form A = Z T Z^T, with the eigenvalues:
    the start of the modal form, and where the probes are placed."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    t: np.ndarray
    z: np.ndarray
    poles: np.ndarray

    @classmethod
    def of(cls, a, b, c) -> _RealSchur:
        a, b, c = _balanced(a, b, c)
        t, z = scipy.linalg.schur(a, output="real", check_finite=False)
        return cls(a, b, c, t, z, _quasi_triangular_eigenvalues(t))


def _block_diagonal(t: np.ndarray, z: np.ndarray):
    """A = V T W with W = V^-1 and T block diagonal in real Schur form (Bavely and
    Stewart), from A's real Schur form Z T Z^T (overwritten): returns T, V, W and the
    blocks as (first, end) index pairs. Each block, starting from one Schur block, is
    decoupled from the rest by the Sylvester equation T11 X - X T22 = -T12; while X
    exceeds DECOUPLING, the eigenvalue of the rest nearest the mean of the block's
    (its trace over its size) is moved next to it (dtrexc) and joins it."""
    n = len(t)
    v, w = z.copy(), z.T.copy()
    blocks, i = [], 0
    while i < n:
        j = i + _schur_block(t, i)
        while j < n:
            x, scale, info = dtrsyl(t[i:j, i:j], t[j:, j:], -t[i:j, j:], isgn=-1)
            if info == 0 and scale == 1.0 and np.all(np.abs(x) <= DECOUPLING):
                break
            nearest = _nearest_block(t, j, np.trace(t[i:j, i:j]) / (j - i))
            if nearest != j:
                trailing, q, _ = dtrexc(t[j:, j:], np.eye(n - j), nearest - j + 1, 1)
                t[j:, j:] = trailing
                t[:j, j:] = t[:j, j:] @ q
                v[:, j:] = v[:, j:] @ q
                w[j:, :] = q.T @ w[j:, :]
            j += _schur_block(t, j)
        if j < n:
            t[i:j, j:] = 0.0
            v[:, j:] += v[:, i:j] @ x
            w[i:j, :] -= x @ w[j:, :]
        blocks.append((i, j))
        i = j
    return t, v, w, blocks


def _schur_block(t: np.ndarray, i: int) -> int:
    """Size of the real Schur form's diagonal block starting at row i: 2 for a pair."""
    return 2 if i + 1 < len(t) and t[i + 1, i] != 0 else 1


def _nearest_block(t: np.ndarray, start: int, target: complex) -> int:
    """First row of the Schur block at or after ``start`` with the eigenvalue nearest
    ``target``."""
    trailing = t[start:, start:]
    row = int(np.argmin(np.abs(_quasi_triangular_eigenvalues(trailing) - target)))
    return start + (row - 1 if row and trailing[row, row - 1] != 0 else row)


def _quasi_triangular_eigenvalues(t: np.ndarray) -> np.ndarray:
    """The eigenvalues of a real Schur form, row by row: a 1 x 1 block's entry, a
    2 x 2 block's pair (from its trace and determinant)."""
    eigenvalues = np.diag(t).astype(complex)
    first = np.flatnonzero(np.diag(t, -1))         # the first rows of the 2 x 2 blocks
    if len(first):
        p, q, r, u = t[first, first], t[first, first + 1], t[first + 1, first], t[first + 1, first + 1]
        root = np.sqrt(((p - u) / 2) ** 2 + q * r + 0j)
        eigenvalues[first], eigenvalues[first + 1] = (p + u) / 2 + root, (p + u) / 2 - root
    return eigenvalues


class _ModalForm:
    """C (s I - A)^-1 B + D as a sum over poles and clusters, from the block-diagonal
    form of the balanced A refined by one Newton step (see the module docstring)."""

    def __init__(self, schur: _RealSchur, d):
        a, b, c = schur.a, schur.b, schur.c
        t, v, w, blocks = _block_diagonal(schur.t.copy(), schur.z)
        n = len(a)
        self.condition = float(np.linalg.norm(v, 1) * np.linalg.norm(w, 1))     # 1-norm: W = V^-1 is at hand
        left = _extended_product(c, v).astype(float)
        right = w @ b
        right += w @ (b - v.astype(np.longdouble) @ right).astype(float)      # V^-1 B, refined
        k = w @ (_extended_product(a, v) - _extended_product(t.T, v.T).T).astype(float)  # what T missed of A
        decouple = np.zeros((n, n))
        for i, j in blocks:      # T is block diagonal: the blocks before and after apart
            for rest in (slice(0, i), slice(j, n)):
                if rest.stop > rest.start:
                    x, scale, _ = dtrsyl(t[i:j, i:j], t[rest, rest], -k[i:j, rest], isgn=-1)
                    decouple[i:j, rest] = x / scale
        owner = np.repeat(np.arange(len(blocks)), [j - i for i, j in blocks])
        coupled = np.zeros((len(blocks), len(blocks)), bool)
        rows, cols = np.nonzero(np.abs(decouple) > COUPLED)
        coupled[owner[rows], owner[cols]] = True
        _, group = connected_components(coupled | coupled.T, directed=False)
        member = group[owner]
        same = member[:, None] == member[None, :]
        decouple[same] = 0.0
        left += left @ decouple
        right -= decouple @ right
        t = np.where(same, t + k, 0.0)
        self.shape = (c.shape[0], b.shape[1])
        groups = [np.flatnonzero(member == g) for g in range(member.max() + 1)]
        modes = {}                 # group -> its refined modes, where they are a basis
        for size in {len(index) for index in groups if 1 < len(index) <= SMALL_CLUSTER}:
            which = [g for g, index in enumerate(groups) if len(index) == size]
            lam, x, usable = _refined_modes(np.array([t[np.ix_(groups[g], groups[g])] for g in which]))
            modes.update({g: (lam[j], x[j]) for j, g in enumerate(which) if usable[j]})
        real, pairs, small, self.clusters = [], [], [], []    # (pole, left, right) and blocks
        for g, index in enumerate(groups):
            block = t[np.ix_(index, index)]
            if len(index) == 1:
                real.append((block[0, 0], left[:, index[0]], right[index[0]]))
            elif g in modes:
                lam, x = modes[g]
                shapes, inverse = left[:, index] @ x, np.linalg.solve(x, right[index])
                for q in range(len(lam)):
                    if lam[q].imag > 0:        # its conjugate is the pair's other half
                        pairs.append((lam[q], shapes[:, q], inverse[q]))
                    elif lam[q].imag == 0:
                        real.append((lam[q].real, shapes[:, q].real, inverse[q].real))
            elif len(index) <= SMALL_CLUSTER:
                # every entry of the block's own resolvent (repeated modes: the double
                # stage's identical loops); quad2005_local's block of 7 entered so is
                # 3.7e-13 per channel, by the triangle of its real Schur form 3e-11
                small.append((block, index))
            else:
                self.clusters.append(_Cluster(block, left[:, index], right[index]))
        self.real_poles = np.array([pole for pole, _, _ in real])
        self.pair_poles = np.array([pole for pole, _, _ in pairs], dtype=complex)
        self.small = [block for block, _ in small]
        # Every residue is real, so H is a complex matrix of weights times a real one:
        # two real products, half the work of a complex one. A pair's r / (s - p) +
        # conj(r) / (s - conj(p)) is Re r (w + conj-pole w) + Im r i (w - conj-pole w);
        # a small cluster's residues are its real block's resolvent's entries, C_i B_j.
        pair_residues = _outer_rows([l for _, l, _ in pairs], [r for _, _, r in pairs], self.shape, complex)
        self.residues = np.concatenate(
            [_outer_rows([l for _, l, _ in real], [r for _, _, r in real], self.shape),
             pair_residues.real, pair_residues.imag]
            + [_outer_rows(left[:, np.repeat(index, len(index))].T, right[np.tile(index, len(index))], self.shape)
               for _, index in small]
            + [d.reshape(1, -1)])
        self.poles = np.concatenate([self.real_poles, self.pair_poles, self.pair_poles.conj()]
                                    + [np.linalg.eigvals(block) for block in self.small]
                                    + [cluster.poles for cluster in self.clusters])
        self.largest_cluster = max([len(block) for block in self.small] + [len(cl.poles) for cl in self.clusters],
                                   default=0)

    @staticmethod
    def task_size(count: int, threads: int) -> int:
        return TASK

    def fill(self, s: np.ndarray, out: np.ndarray) -> None:
        """H at ``s`` (rad/s, complex) into ``out`` (frequency, output, input; C-contiguous)."""
        p, m = self.shape
        chunk_size = int(np.clip(PRODUCT // (2 * p * m), 1, TASK))
        products = np.empty((2 * chunk_size, p * m))     # the real and imaginary parts of a chunk
        for start in range(0, len(s), chunk_size):
            part = s[start:start + chunk_size]
            count = len(part)
            pole, conj = 1 / (part[:, None] - self.pair_poles), 1 / (part[:, None] - self.pair_poles.conj())
            weights = np.hstack([1 / (part[:, None] - self.real_poles), pole + conj, 1j * (pole - conj)]
                                + [_resolvent(block, part) for block in self.small]
                                + [np.ones((count, 1))])
            np.matmul(np.vstack([weights.real, weights.imag]), self.residues, out=products[:2 * count])
            chunk = out[start:start + count]
            flat = chunk.reshape(count, -1)
            flat.real, flat.imag = products[:count], products[count:2 * count]
            for cluster in self.clusters:
                chunk += cluster.response(part)


def _refined_modes(blocks: np.ndarray):
    """The eigenvalues (k x n) and eigenvectors (k x n x n) of small real blocks of one
    size (k x n x n), each refined by one Newton step with the residual in extended
    precision (as the whole form is), and which of the blocks they are a basis to sum
    by: not those of a condition above PAIR_CONDITION, nor those whose step is above
    COUPLED (repeated or nearly repeated modes, whose eigenvectors one double precision
    solve does not fix). Unrefined, quad2005_local's cluster of 7 (condition 94, two
    modes 2e-3 1/s apart) summed over its modes is 5e-11 off per channel; refined,
    3.5e-13."""
    lam, x = (part.astype(complex) for part in np.linalg.eig(blocks))   # real when every mode is
    usable = np.linalg.cond(x) <= PAIR_CONDITION      # the others are not solved with
    basis, values = x[usable], lam[usable]
    residual = (blocks[usable].astype(np.longdouble) @ basis.astype(np.clongdouble)
                - basis * values[:, None, :].astype(np.clongdouble))
    k = np.linalg.solve(basis, residual.astype(complex))          # X^-1 T X = diag(lam) + K
    apart = ~np.eye(blocks.shape[1], dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore"):      # repeated modes: not used
        step = np.where(apart, k / np.where(apart, values[:, None, :] - values[:, :, None], 1.0), 0.0)
        refined, moved = values + np.diagonal(k, axis1=1, axis2=2), basis + basis @ step
    real = values.imag == 0                                       # a real mode stays real
    lam[usable] = np.where(real, refined.real, refined)
    x[usable] = np.where(real[:, None, :], moved.real, moved)
    usable[usable] = np.max(np.abs(step), axis=(1, 2)) <= COUPLED     # False where not finite
    return lam, x, usable


def _outer_rows(lefts, rights, shape: tuple[int, int], dtype=float) -> np.ndarray:
    """Row k: the outer product of lefts[k] (p) and rights[k] (m), flattened: (K, p m)."""
    lefts = np.asarray(lefts, dtype=dtype).reshape(-1, shape[0])
    rights = np.asarray(rights, dtype=dtype).reshape(-1, shape[1])
    return (lefts[:, :, None] * rights[:, None, :]).reshape(len(lefts), shape[0] * shape[1])


def _extended_product(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """x @ y in extended precision (numpy's longdouble, which has no BLAS), summed over
    the nonzero entries of x alone: a suspension's A and C and the block-diagonal T are
    mostly zeros (quad2005_local: 10 %, 3 % and 2 % of their entries)."""
    rows, cols = np.nonzero(x)          # row by row: each row's terms are adjacent
    terms = x[rows, cols][:, None].astype(np.longdouble) * y[cols].astype(np.longdouble)
    out = np.zeros((x.shape[0], y.shape[1]), dtype=np.longdouble)
    if len(rows):
        starts = np.flatnonzero(np.r_[True, rows[1:] != rows[:-1]])
        out[rows[starts]] = np.add.reduceat(terms, starts, axis=0)
    return out


def _resolvent(block: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The entries of (s I - B)^-1, row by row, for a small real block B at every s:
    columns of the weights of a small cluster's residues."""
    n = len(block)
    return np.linalg.inv(s[:, None, None] * np.eye(n) - block).reshape(len(s), n * n)


class _Cluster:
    """C_c (s I - T_c)^-1 B_c for a block of modes kept together, on the side with
    fewer columns: LU solves of the block itself, one per frequency, batched over a
    chunk of frequencies (numpy's batched solve loops in C). Measured per channel on
    the double stage: 1e-10, about what one step of refinement gives at twice the
    cost (6e-11), and what triangular solves of the block's Schur form give refined
    (1.2e-10).
    Solving in a basis of the columns' span (rank 36 of 66 on the double stage) did
    not pay: mapping back costs what the smaller solves save."""

    def __init__(self, block, left, right):
        self.transposed = left.shape[0] < right.shape[1]
        if self.transposed:
            block, left, right = block.T, right.T, left.T
        self.block, self.poles = block, np.linalg.eigvals(block)
        self.left, self.right = left.astype(complex), right.astype(complex)

    def response(self, s: np.ndarray) -> np.ndarray:
        """Its part of H at ``s``: (frequency, output, input)."""
        n, r = self.right.shape
        shifted = s[:, None, None] * np.eye(n) - self.block
        x = np.linalg.solve(shifted, np.broadcast_to(self.right, (len(s), n, r)))   # loops in C
        # the outputs by one large product, x laid out as (state, frequency x column)
        y = (self.left @ np.ascontiguousarray(x.transpose(1, 0, 2)).reshape(n, -1)).reshape(-1, len(s), r)
        return y.transpose(1, 2, 0) if self.transposed else y.transpose(1, 0, 2)


class _Probes:
    """Refined LU solves at probe frequencies of each band (``count`` spread evenly in
    it, as many nearest the least damped of ``poles`` in it), to judge a response by:
    per channel, relative to each channel's largest value (channels below 1e-12 of
    the largest are not judged). The solves run in one of ``threads`` (one task: a thread
    waiting for the GIL waits up to its 5 ms switch interval, so the task holds few
    Python steps) until the first judgement waits for them."""

    def __init__(self, a, b, c, d, s, bands, poles, count: int, extended: bool | None, threads: _Threads):
        self.index = [band[_probes(s[band], poles, count)] if len(band) else band for band in bands]
        self.union = np.unique(np.concatenate(self.index))
        self.reference = np.empty((len(self.union),) + d.shape, dtype=complex)
        self.solving = threads.submit(_Direct(a, b, c, d, extended, beside=True).fill, s[self.union],
                                      self.reference)

    def errors(self, h: np.ndarray, channel_scale: np.ndarray) -> list[float]:
        """The largest per-channel error of h at each band's probes."""
        self.solving.result()
        kept = channel_scale > 1e-12 * channel_scale.max()
        out = []
        for index in self.index:
            if len(index) == 0:
                out.append(0.0)
                continue
            reference = self.reference[np.searchsorted(self.union, index)]
            with np.errstate(invalid="ignore"):     # at a pole (reference not finite): not judged
                miss = np.where(np.isfinite(reference), np.abs(h[index] - reference), 0.0)
            out.append(float(np.max(np.max(miss, axis=0)[kept] / channel_scale[kept])) if np.any(kept)
                       else float(np.max(miss)))
        return out
