"""The fast MIMO frequency response: accurate where the modal form is, and where it is not."""

import numpy as np
import pytest
import scipy.linalg

from idworkbench.system.freqresp import frequency_response


def direct(a, b, c, d, f):
    """The reference, independent of the module: LU solves refined four times with the
    residual in extended precision (numpy's longdouble)."""
    out = []
    a_long = a.astype(np.longdouble)
    for x in f:
        s = 2j * np.pi * x
        m = s * np.eye(len(a)) - a
        y = np.linalg.solve(m, b).astype(np.clongdouble)
        for _ in range(4):    # the residual of s I - A itself (m rounds its diagonal)
            residual = b.astype(np.clongdouble) - (np.clongdouble(s) * y - a_long @ y)
            y = y + np.linalg.solve(m, residual.astype(complex))
        out.append((c.astype(np.longdouble) @ y).astype(complex) + d)
    return np.stack(out)


def lightly_damped(n_modes, n_in, n_out, seed):
    """A structure-like system: lightly damped modes in a random basis."""
    rng = np.random.default_rng(seed)
    wn = 2 * np.pi * np.logspace(-1, 2, n_modes)
    zeta = rng.uniform(1e-4, 0.05, n_modes)
    blocks = [np.array([[0, 1], [-w ** 2, -2 * z * w]]) for w, z in zip(wn, zeta)]
    a = scipy.linalg.block_diag(*blocks)
    # a random basis of condition 30: a plain Gaussian one (condition 1e3-1e5 at n = 60)
    # makes the answer itself uncertain at 1e-9 in double precision, whatever the method
    q, _ = np.linalg.qr(rng.normal(size=a.shape))
    t = q * np.logspace(0, 1.5, len(a))
    a = t @ a @ np.linalg.inv(t)
    return a, rng.normal(size=(2 * n_modes, n_in)), rng.normal(size=(n_out, 2 * n_modes)), \
        rng.normal(size=(n_out, n_in))


def relative_error(h, ref):
    return np.max(np.linalg.norm(h - ref, axis=(1, 2)) / np.linalg.norm(ref, axis=(1, 2)))


def per_channel_error(h, ref):
    """Worst error of each channel relative to that channel's largest value (channels
    above 1e-12 of the largest): the accuracy promised, channel by channel."""
    scale = np.max(np.abs(ref), axis=0)
    kept = scale > 1e-12 * scale.max()
    return float(np.max(np.max(np.abs(h - ref), axis=0)[kept] / scale[kept]))


@pytest.mark.parametrize("seed", range(5))
def test_accurate_at_every_frequency_including_the_resonances(seed):
    a, b, c, d = lightly_damped(30, 7, 9, seed)
    f = np.sort(np.concatenate([np.logspace(-2, 3, 400), np.abs(np.linalg.eigvals(a).imag) / (2 * np.pi)]))
    h = frequency_response(a, b, c, d, f)
    assert per_channel_error(h, direct(a, b, c, d, f)) < 1e-9


@pytest.mark.parametrize("size", [8, 12])
@pytest.mark.parametrize("name", ["quad2005", "quad2005_damped", "quad2005_local", "stanford_platform",
                                  "double_stage", "bsc_reference"])
def test_accurate_per_channel_on_the_builtin_closed_loops(name, size):
    """Real models, every channel of a random selection to 1e-9 of its largest value.
    8 x 8 (few channels) of a model of 100 states or more takes the Schur path, the
    rest the refined block-modal form, and none is solved by LU; the double stage's
    twelve identical geophone calibrations and blends are Jordan chains, solved as
    clusters (the only models here whose modal form has one larger than 8 modes are
    it and bsc_reference, which carries it)."""
    import idworkbench as iw
    from idworkbench.system.signals import build
    cl = build(iw.load_model(name)).closed_loop()
    # the reference costs n^2 per point: fewer for the largest models
    f = np.logspace(-2, 3, 60 if name in ("bsc_reference", "double_stage") else 300)
    rng = np.random.default_rng(0)
    i = rng.choice(cl.ninputs, size=min(size, cl.ninputs), replace=False)
    o = rng.choice(cl.noutputs, size=min(size, cl.noutputs), replace=False)
    a, b, c, d = cl.A, cl.B[:, i], cl.C[o], cl.D[np.ix_(o, i)]
    h, info = frequency_response(a, b, c, d, f, report=True)
    if min(len(i), len(o)) <= 8 and len(a) >= 100:
        assert info.method == "schur"
    else:
        assert "direct" not in info.method
        assert (info.largest_cluster > 8) == (name in ("double_stage", "bsc_reference"))
    assert per_channel_error(h, direct(a, b, c, d, f)) < 1e-9


def test_the_newton_step_resolves_the_modes_under_high_gain_damping_loops(monkeypatch):
    """quad2005_local, every signal: its OSEM damping loops put entries of 1e5 in A
    beside pendulum modes at 1 rad/s, so a plain eigendecomposition's modal sum is off
    by more than 1e-7 per channel (2e-6 measured); the block-modal form with its
    Newton step in extended precision is right to 1e-12 unchecked. Its loops leave a
    block of 7 modes coupled (two of them 2e-3 1/s apart, basis condition 94): summed
    over that block's own eigenvectors it is 6e-11 off, over the same refined by their
    own Newton step 3e-13."""
    import idworkbench as iw
    from idworkbench.system import freqresp as fr
    from idworkbench.system.signals import build
    cl = build(iw.load_model("quad2005_local")).closed_loop()
    a, b, c, d = cl.A, cl.B, cl.C, cl.D
    poles, vectors = np.linalg.eig(a)
    near = poles[np.abs(poles + 222.615) < 0.01]          # the close pair inside the block of 7
    assert len(near) == 2
    f = np.sort(np.concatenate([np.logspace(-2, 3, 40), np.abs(poles.imag[:20]) / (2 * np.pi),
                                np.abs(near) / (2 * np.pi)]))
    ref = direct(a, b, c, d, f)
    left, right = c @ vectors, np.linalg.solve(vectors, b)
    plain = np.einsum("pk,fk,km->fpm", left, 1 / (2j * np.pi * f[:, None] - poles[None, :]), right) + d
    assert per_channel_error(plain, ref) > 1e-7
    h, info = frequency_response(a, b, c, d, f, method="modal", report=True)
    assert info.largest_cluster == 0 and per_channel_error(h, ref) < 1e-12

    def unrefined(blocks):
        lam, x = np.linalg.eig(blocks)
        return lam, x, np.linalg.cond(x) <= fr.PAIR_CONDITION

    monkeypatch.setattr(fr, "_refined_modes", unrefined)
    assert per_channel_error(frequency_response(a, b, c, d, f, method="modal"), ref) > 1e-11


def test_small_blocks_are_summed_over_their_modes_only_where_those_are_a_basis():
    """Repeated modes (two identical loops) and a Jordan chain have no eigenvectors to
    sum over, so they keep their resolvent; distinct modes are refined to rounding."""
    from idworkbench.system import freqresp as fr
    pair = np.array([[-1.0, 5.0], [-5.0, -1.0]])
    repeated = scipy.linalg.block_diag(pair, pair)
    repeated[0, 2] = 1e-3
    distinct = scipy.linalg.block_diag(pair, pair + np.diag([-1.0, -1.0]))
    distinct[0, 2] = 0.5
    jordan = np.array([[-2.0, 1.0], [0.0, -2.0]])
    assert not fr._refined_modes(jordan[None])[2][0]
    lam, x, usable = fr._refined_modes(np.array([repeated, distinct]))
    assert list(usable) == [False, True]
    assert np.max(np.abs(distinct @ x[1] - x[1] * lam[1])) < 1e-14 * np.abs(distinct).max()
    block = np.array([[-3.0, 2.0, 0.5], [-2.0, -3.0, 1.0], [0.0, 0.0, -7.0]])
    lam, x, usable = fr._refined_modes(block[None])
    lam, x = lam[0], x[0]
    assert usable[0] and np.sum(lam.imag == 0) == 1 and np.all(x[:, lam.imag == 0].imag == 0)
    assert np.max(np.abs(block @ x - x * lam)) < 1e-14 * np.abs(block).max()


def test_defective_matrix_is_solved_as_one_cluster():
    # a chain of identical poles (a Jordan block): no eigenvector basis exists
    n = 12
    a = -2.0 * np.eye(n) + np.diag(np.ones(n - 1), 1)
    rng = np.random.default_rng(3)
    t = rng.normal(size=(n, n))
    a = t @ a @ np.linalg.inv(t)
    b, c, d = rng.normal(size=(n, 10)), rng.normal(size=(11, n)), np.zeros((11, 10))
    f = np.logspace(-3, 2, 200)
    h, info = frequency_response(a, b, c, d, f, report=True)
    assert info.method == "modal" and info.largest_cluster == n
    assert relative_error(h, direct(a, b, c, d, f)) < 1e-12
    few, report = frequency_response(a, b[:, :2], c[:2], d[:2, :2], f, report=True)
    assert "direct" not in report.method and relative_error(few, direct(a, b[:, :2], c[:2], d[:2, :2], f)) < 1e-12


def test_decades_that_miss_the_tolerance_go_to_the_schur_form_then_to_lu():
    """A tolerance no method meets sends every decade down the fallbacks, and the
    answer is still the refined LU one."""
    a, b, c, d = lightly_damped(10, 3, 4, 0)
    f = np.logspace(-2, 2, 80)
    h, info = frequency_response(a, b, c, d, f, tolerance=0.0, report=True)
    assert info.method == "direct" and info.direct_bands == info.bands == 4
    assert per_channel_error(h, direct(a, b, c, d, f)) < 1e-12
    loose, report = frequency_response(a, b, c, d, f, tolerance=1e-3, report=True)
    assert report.method == "modal" and report.schur_bands == report.direct_bands == 0


def test_static_gain_and_shapes():
    h = frequency_response(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((3, 0)), np.ones((3, 2)), [1.0, 2.0])
    assert h.shape == (2, 3, 2) and np.all(h == 1)


def test_frequencies_in_any_order_and_the_peaks_are_in_the_channel_scale():
    """The channel scale the check judges against is taken at every fourth frequency
    and beside each pole, found also when the frequencies are not sorted: the response
    to shuffled frequencies is the sorted one shuffled, and a lightly damped peak
    between the sampled frequencies is in the sample."""
    from idworkbench.system import freqresp as fr
    a, b, c, d = lightly_damped(10, 3, 4, 7)
    f = np.logspace(-1, 2.5, 401)
    order = np.random.default_rng(1).permutation(len(f))
    sorted_h = frequency_response(a, b, c, d, f)
    shuffled_h, report = frequency_response(a, b, c, d, f[order], report=True)
    assert np.allclose(shuffled_h, sorted_h[order], rtol=0, atol=1e-13 * np.abs(sorted_h).max())
    assert report.checked_error < 2e-10
    s = 2j * np.pi * f[order]
    poles = np.linalg.eigvals(a)
    sample = fr._sample(s, poles)
    for p in poles[(np.abs(poles) > np.abs(s).min()) & (np.abs(poles) < np.abs(s).max())]:
        below = np.abs(s[sample])[np.abs(s[sample]) <= np.abs(p)].max()
        above = np.abs(s[sample])[np.abs(s[sample]) >= np.abs(p)].min()
        neighbours = np.sort(np.abs(s))
        k = np.searchsorted(neighbours, np.abs(p))
        assert below == neighbours[k - 1] and above == neighbours[k]


def test_threads_share_the_frequencies_and_give_the_one_thread_answer():
    """The frequencies are shared among as many threads as BLAS had (each calling BLAS
    in one thread): the modal and direct answers are those of one thread to the bit
    (the same products on the same parts), the Schur path's (parts of another size)
    to rounding; and a call too small to pay for a thread stays in the caller's."""
    from threadpoolctl import threadpool_info, threadpool_limits

    import idworkbench as iw
    from idworkbench.system.signals import build
    cl = build(iw.load_model("quad2005_local")).closed_loop()
    a, b, c, d = cl.A, cl.B[:, :48], cl.C[:40], cl.D[:40, :48]     # LU refined in double (40 columns)
    f = np.logspace(-2, 3, 400)
    with threadpool_limits(limits=2, user_api="blas"):
        available = min(2, max(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"))
        shared = {m: frequency_response(a, b, c, d, f, method=m, report=True) for m in ("auto", "schur", "direct")}
        small = frequency_response(a, b, c, d, f[:5], report=True)[1]
    with threadpool_limits(limits=1, user_api="blas"):
        alone = {m: frequency_response(a, b, c, d, f, method=m, report=True) for m in ("auto", "schur", "direct")}
    for method in shared:
        assert shared[method][1].threads == available and alone[method][1].threads == 1
    assert small.threads == 1
    assert shared["auto"][1].method == "modal"
    assert np.array_equal(shared["auto"][0], alone["auto"][0])
    assert np.array_equal(shared["direct"][0], alone["direct"][0])
    assert per_channel_error(shared["schur"][0], alone["schur"][0]) < 1e-13
    assert per_channel_error(shared["auto"][0], shared["direct"][0]) < 1e-9


def test_the_newton_steps_extended_products_skip_zeros_and_keep_extended_precision():
    """x @ y summed over x's nonzero entries, in longdouble: the same as the full
    longdouble product, for a sparse x with empty rows and for an x of zeros; and the
    Schur form's eigenvalues read off its blocks are A's."""
    from idworkbench.system import freqresp as fr
    rng = np.random.default_rng(4)
    x = rng.normal(size=(9, 7)) * (rng.random((9, 7)) < 0.3)
    x[2] = 0.0
    y = rng.normal(size=(7, 5)) * 10.0 ** rng.integers(-8, 8, size=(7, 5))
    full = x.astype(np.longdouble) @ y.astype(np.longdouble)
    ours = fr._extended_product(x, y)
    assert ours.dtype == np.longdouble
    assert np.all(np.abs(ours - full) <= 1e-18 * np.abs(x).astype(np.longdouble) @ np.abs(y).astype(np.longdouble))
    assert np.all(fr._extended_product(np.zeros((3, 7)), y) == 0)
    a = lightly_damped(6, 1, 1, 2)[0] + np.diag(np.r_[-3.0, -5.0, np.zeros(10)])
    schur = fr._RealSchur.of(a, np.ones((12, 1)), np.ones((1, 12)))
    assert np.allclose(np.sort_complex(schur.poles), np.sort_complex(np.linalg.eigvals(a)), rtol=1e-9, atol=0)


def test_a_frequency_at_a_pole_is_not_finite_and_does_not_blind_the_check():
    """0 Hz asked of a model with a free mode (an integrator beside quad2005_local's
    loops): H there is not finite, the LU reference there is not judged, and the
    channel scale is taken from the finite values, so the check still sees every
    channel: the other frequencies are right, and a tolerance no path meets still
    sends every decade to LU."""
    import idworkbench as iw
    from idworkbench.system.signals import build
    cl = build(iw.load_model("quad2005_local")).closed_loop()
    n = cl.nstates
    a = np.block([[cl.A, np.zeros((n, 1))], [np.zeros((1, n)), np.zeros((1, 1))]])
    b, c, d = np.vstack([cl.B[:, :48], np.ones((1, 48))]), np.hstack([cl.C[:40], np.ones((40, 1))]), cl.D[:40, :48]
    f = np.r_[0.0, np.logspace(-2, 3, 400)]
    with np.errstate(divide="ignore", invalid="ignore"):
        h, report = frequency_response(a, b, c, d, f, report=True)
        ref = frequency_response(a, b, c, d, f, method="direct")
        strict = frequency_response(a, b, c, d, f, tolerance=0.0, report=True)[1]
    assert not np.any(np.isfinite(h[0])) and np.all(np.isfinite(h[1:]))
    assert report.method == "modal" and 0 < report.checked_error < 1e-10
    assert per_channel_error(h[1:], ref[1:]) < 1e-9
    assert strict.method == "direct" and strict.direct_bands == strict.bands
