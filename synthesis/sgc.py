"""The change of variables of Scherer, Gahinet & Chilali (1997): the closed loop's
Lyapunov matrix and the controller as new variables (X, Y, A^, B^, C^, D^) in which
the H-infinity and H2 conditions of any channels are LMIs, and the controller back
from them. Shared by the H2 and mixed designs, the full H-infinity form and the
stable controller's."""

from __future__ import annotations

import cvxpy as cp
import numpy as np

from .errors import SynthesisError
from .lmi import STRICT, _sym
from .plant import GeneralizedPlant
from .verify import Controller


# ---------------------------------------------------------------------------------------
# H2 and mixed H2 / H-infinity output feedback: the change of variables of SGC (1997)
def _sgc_variables(p: GeneralizedPlant, strictly_proper: bool):
    n, nw, nu, nz, ny = p.sizes
    v = dict(X=cp.Variable((n, n), symmetric=True), Y=cp.Variable((n, n), symmetric=True),
             K=cp.Variable((n, n)), L=cp.Variable((n, ny)), M=cp.Variable((nu, n)))
    v["N"] = np.zeros((nu, ny)) if strictly_proper else cp.Variable((nu, ny))
    return v


def _sgc_blocks(p: GeneralizedPlant, v, w_idx, z_idx):
    """The closed loop in the new variables for the channels w_idx -> z_idx."""
    n = p.A.shape[0]
    x, y, k, l, m, nn = v["X"], v["Y"], v["K"], v["L"], v["M"], v["N"]
    b1, c1 = p.B1[:, w_idx], p.C1[z_idx]
    d11, d12, d21 = p.D11[np.ix_(z_idx, w_idx)], p.D12[z_idx], p.D21[:, w_idx]
    big_a = cp.bmat([[p.A @ x + p.B2 @ m, p.A + p.B2 @ nn @ p.C2], [k, y @ p.A + l @ p.C2]])
    big_b = cp.bmat([[b1 + p.B2 @ nn @ d21], [y @ b1 + l @ d21]])
    big_c = cp.bmat([[c1 @ x + d12 @ m, c1 + d12 @ nn @ p.C2]])
    big_d = d11 + d12 @ nn @ d21
    big_x = cp.bmat([[x, np.eye(n)], [np.eye(n), y]])
    return big_a, big_b, big_c, big_d, big_x


def _sgc_hinf(p, v, w_idx, z_idx, g, margin=STRICT):
    a, b, c, d, _ = _sgc_blocks(p, v, w_idx, z_idx)
    nw, nz = len(w_idx), len(z_idx)
    m = cp.bmat([[a + a.T, b, c.T], [b.T, -g * np.eye(nw), d.T], [c, d, -g * np.eye(nz)]])
    return [_sym(m) << -margin * np.eye(m.shape[0])]


def _sgc_h2(p, v, w_idx, z_idx, nu2):
    a, b, c, d, big_x = _sgc_blocks(p, v, w_idx, z_idx)
    n2, nw, nz = 2 * p.A.shape[0], len(w_idx), len(z_idx)
    wv = cp.Variable((nz, nz), symmetric=True)
    m1 = cp.bmat([[a + a.T, b], [b.T, -np.eye(nw)]])
    m2 = cp.bmat([[big_x, c.T], [c, wv]])
    cons = [_sym(m1) << -STRICT * np.eye(n2 + nw), _sym(m2) >> STRICT * np.eye(n2 + nz),
            cp.trace(wv) <= nu2]
    if not isinstance(d, np.ndarray):
        cons.append(d == 0)
    elif np.any(d):
        raise SynthesisError(f"{p.name}: H2 needs no direct path from w to z (D11 = 0 on the "
                             "H2 channels); weight the performance outputs with a roll-off")
    return cons


def _sgc_controller(p: GeneralizedPlant, v) -> Controller:
    x, y = v["X"].value, v["Y"].value
    k, l, m = v["K"].value, v["L"].value, v["M"].value
    dk = v["N"] if isinstance(v["N"], np.ndarray) else v["N"].value
    n = x.shape[0]
    u_, sv, vt = np.linalg.svd(np.eye(n) - x @ y)        # M N' = I - X Y, balanced factors
    mm, nn = u_ * np.sqrt(sv), vt.T * np.sqrt(sv)
    ck = np.linalg.solve(mm, (m - dk @ p.C2 @ x).T).T
    bk = np.linalg.solve(nn, l - y @ p.B2 @ dk)
    rest = k - nn @ bk @ p.C2 @ x - y @ p.B2 @ ck @ mm.T - y @ (p.A + p.B2 @ dk @ p.C2) @ x
    ak = np.linalg.solve(mm, np.linalg.solve(nn, rest).T).T
    return Controller(ak, bk, ck, dk)
