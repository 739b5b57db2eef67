"""The fast MIMO frequency response: accurate where the modal form is, and where it is not."""

import numpy as np
import pytest
import scipy.linalg

from idworkbench.system.freqresp import frequency_response


def direct(a, b, c, d, f):
    return np.stack([c @ np.linalg.solve(2j * np.pi * x * np.eye(len(a)) - a, b) + d for x in f])


def lightly_damped(n_modes, n_in, n_out, seed):
    """A structure-like system: lightly damped modes in a random basis."""
    rng = np.random.default_rng(seed)
    wn = 2 * np.pi * np.logspace(-1, 2, n_modes)
    zeta = rng.uniform(1e-4, 0.05, n_modes)
    blocks = [np.array([[0, 1], [-w ** 2, -2 * z * w]]) for w, z in zip(wn, zeta)]
    a = scipy.linalg.block_diag(*blocks)
    t = rng.normal(size=a.shape)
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


@pytest.mark.parametrize("name", ["quad2005", "quad2005_damped", "quad2005_local", "stanford_platform",
                                  "double_stage"])
def test_accurate_per_channel_on_the_builtin_closed_loops(name):
    """Real models, every channel of a random 8 x 8 selection to 1e-9 of its largest
    value. The double stage's twelve identical geophone calibrations and blends give
    Jordan chains: no eigenvector basis, so auto must notice and end on per-frequency
    LU, which a 30-digit reference showed right to 1e-15. quad2005_local (damping on
    all four stages) is the hard one: its modal sums are right to 1e-8 per channel,
    not 1e-9, on some bands."""
    import idworkbench as iw
    from idworkbench.system.signals import build
    cl = build(iw.load_model(name)).closed_loop()
    f = np.logspace(-2, 3, 300)
    rng = np.random.default_rng(0)
    i = rng.choice(cl.ninputs, size=min(8, cl.ninputs), replace=False)
    o = rng.choice(cl.noutputs, size=min(8, cl.noutputs), replace=False)
    a, b, c, d = cl.A, cl.B[:, i], cl.C[o], cl.D[np.ix_(o, i)]
    h, info = frequency_response(a, b, c, d, f, report=True)
    if name == "double_stage":
        assert info.method == "direct"
    elif name != "quad2005_local":
        assert info.method == "modal"
    assert per_channel_error(h, direct(a, b, c, d, f)) < 1e-9


def test_shifted_bands_resolve_the_pendulum_modes_under_stiff_wires():
    """The damped quad's closed loop with every signal: one eigenvector basis of A is
    accurate to eps |A| (wires near 1e4 rad/s), 2.3e-9 per channel at the pendulum
    modes; the bands' shifted inverses resolve them to 1e-9 or better unchecked."""
    import idworkbench as iw
    from idworkbench.system.signals import build
    cl = build(iw.load_model("quad2005_damped")).closed_loop()
    f = np.logspace(-2, 3, 400)
    h = frequency_response(cl.A, cl.B, cl.C, cl.D, f, method="modal")
    assert per_channel_error(h, direct(cl.A, cl.B, cl.C, cl.D, f)) < 1e-9


def test_defective_matrix_falls_back_to_direct_solves():
    # a chain of identical poles (a Jordan block): no eigenvector basis exists
    n = 12
    a = -2.0 * np.eye(n) + np.diag(np.ones(n - 1), 1)
    rng = np.random.default_rng(3)
    t = rng.normal(size=(n, n))
    a = t @ a @ np.linalg.inv(t)
    b, c, d = rng.normal(size=(n, 3)), rng.normal(size=(4, n)), np.zeros((4, 3))
    f = np.logspace(-3, 2, 200)
    h, info = frequency_response(a, b, c, d, f, report=True)
    assert info.method == "direct"
    assert relative_error(h, direct(a, b, c, d, f)) < 1e-12
    # the modal sum alone is visibly wrong here: that is why the check exists
    modal = frequency_response(a, b, c, d, f, method="modal")
    assert relative_error(modal, direct(a, b, c, d, f)) > 1e-7


def test_static_gain_and_shapes():
    h = frequency_response(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((3, 0)), np.ones((3, 2)), [1.0, 2.0])
    assert h.shape == (2, 3, 2) and np.all(h == 1)
