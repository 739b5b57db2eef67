"""Generalized plants: the standard form every synthesis method in this package solves.

::

    dx = A x  + B1 w  + B2 u
    z  = C1 x + D11 w + D12 u          (performance: weighted motion, weighted effort)
    y  = C2 x + D21 w + D22 u          (measurements)

``w`` are disturbances (ground motion, sensor and actuator noise, through weights),
``u`` the controls (actuator drives). A plant is built from a model by signal name
(:func:`from_system`), or read from a file written by anyone (:func:`load_plant`:
``.npz`` with the keys above, as COMPleib's plants are stored, or ``.json``).

:func:`check_assumptions` says which standard assumption a plant violates
(stabilizability, detectability, rank of D12 and D21, imaginary-axis zeros); the
LMI methods need only the first two, the Riccati methods all of them.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import control
import numpy as np

from .errors import PlantError, SynthesisError

KEYS = ("A", "B1", "B2", "C1", "C2", "D11", "D12", "D21", "D22")
PLANT_BYTES = 256 * 2 ** 20    # the largest array a plant file may hold, uncompressed (a plant an LMI can
                               # solve is far smaller: 1,000 states are 8 MB)


@dataclass(frozen=True)
class GeneralizedPlant:
    """Continuous-time generalized plant, with names for w, u, z and y."""

    A: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    C1: np.ndarray
    C2: np.ndarray
    D11: np.ndarray
    D12: np.ndarray
    D21: np.ndarray
    D22: np.ndarray
    disturbances: tuple[str, ...] = ()
    controls: tuple[str, ...] = ()
    performance: tuple[str, ...] = ()
    measurements: tuple[str, ...] = ()
    name: str = "plant"

    def __post_init__(self):
        n, nw, nu, nz, ny = self.sizes
        expected = {"A": (n, n), "B1": (n, nw), "B2": (n, nu), "C1": (nz, n), "C2": (ny, n),
                    "D11": (nz, nw), "D12": (nz, nu), "D21": (ny, nw), "D22": (ny, nu)}
        for key, shape in expected.items():
            if getattr(self, key).shape != shape:
                raise PlantError(f"{self.name}: {key} has shape {getattr(self, key).shape}, "
                                 f"expected {shape} from A, B1, B2, C1 and C2")
        for attr, size, prefix in (("disturbances", nw, "w"), ("controls", nu, "u"),
                                   ("performance", nz, "z"), ("measurements", ny, "y")):
            names = getattr(self, attr)
            if not names:
                object.__setattr__(self, attr, tuple(f"{prefix}{i}" for i in range(size)))
            elif len(names) != size:
                raise PlantError(f"{self.name}: {len(names)} {attr} names for {size} channels")

    @property
    def sizes(self) -> tuple[int, int, int, int, int]:
        """(states, disturbances, controls, performance outputs, measurements)."""
        return (self.A.shape[0], self.B1.shape[1], self.B2.shape[1], self.C1.shape[0],
                self.C2.shape[0])

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], **names) -> GeneralizedPlant:
        """From A, B1, B2, C1, C2 and any of the D blocks (missing D blocks are zero)."""
        a = np.atleast_2d(np.asarray(arrays["A"], dtype=float))
        b1, b2 = (np.asarray(arrays[k], dtype=float).reshape(a.shape[0], -1) for k in ("B1", "B2"))
        c1, c2 = (np.asarray(arrays[k], dtype=float).reshape(-1, a.shape[0]) for k in ("C1", "C2"))
        shapes = {"D11": (c1.shape[0], b1.shape[1]), "D12": (c1.shape[0], b2.shape[1]),
                  "D21": (c2.shape[0], b1.shape[1]), "D22": (c2.shape[0], b2.shape[1])}
        ds = {}
        for k, s in shapes.items():
            d = np.asarray(arrays[k], dtype=float) if k in arrays else np.zeros(s)
            if d.size != s[0] * s[1]:
                raise PlantError(f"{k} has shape {d.shape}, expected {s} from A, B1, B2, C1 and C2")
            ds[k] = d.reshape(s)
        for k, m in {"A": a, "B1": b1, "B2": b2, "C1": c1, "C2": c2, **ds}.items():
            if not np.all(np.isfinite(m)):
                bad = np.argwhere(~np.isfinite(m))[0]
                raise PlantError(f"{k}[{bad[0]}, {bad[1]}] is {m[tuple(bad)]}: a plant's matrices must be finite")
        return cls(a, b1, b2, c1, c2, **ds, **names)

    def statespace(self) -> control.StateSpace:
        """The plant as one named python-control system, inputs [w, u], outputs [z, y]."""
        return control.ss(self.A, np.hstack([self.B1, self.B2]), np.vstack([self.C1, self.C2]),
                          np.block([[self.D11, self.D12], [self.D21, self.D22]]),
                          inputs=list(self.disturbances + self.controls),
                          outputs=list(self.performance + self.measurements), name=self.name)

    def similar(self, t: np.ndarray, t_inv: np.ndarray | None = None) -> GeneralizedPlant:
        """The same plant in state coordinates x = T x_new."""
        ti = np.linalg.inv(t) if t_inv is None else t_inv
        return self._replace(A=ti @ self.A @ t, B1=ti @ self.B1, B2=ti @ self.B2,
                             C1=self.C1 @ t, C2=self.C2 @ t)

    def _replace(self, **changes) -> GeneralizedPlant:
        values = {k: getattr(self, k) for k in KEYS + ("disturbances", "controls", "performance",
                                                       "measurements", "name")}
        values.update(changes)
        return GeneralizedPlant(**values)

    def __str__(self) -> str:
        n, nw, nu, nz, ny = self.sizes
        return (f"GeneralizedPlant {self.name}: {n} states, {nw} disturbances, {nu} controls, "
                f"{nz} performance outputs, {ny} measurements")


# ---------------------------------------------------------------------------------------
# Files
def load_plant(path: str | Path) -> GeneralizedPlant:
    """Read a plant from ``.npz`` (keys A, B1, B2, C1, C2, D11, D12, D21[, D22]) or ``.json``
    (the same keys as nested lists, plus optional name lists)."""
    path = Path(path)
    try:
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as f:
                # compressed members can expand far beyond the file (7 MB had asked for
                # 6.7 GiB): each is checked, uncompressed, before it is read
                for k in f.files:
                    size = f.zip.getinfo(f"{k}.npy").file_size
                    if size > PLANT_BYTES:
                        raise PlantError(f"{path}: array {k} holds {size / 2 ** 30:.3g} GiB, over the limit "
                                         f"of {PLANT_BYTES / 2 ** 30:.3g} GiB (synthesis.plant.PLANT_BYTES)")
                arrays = {k: f[k] for k in f.files}
            names = {k: tuple(str(s) for s in arrays.pop(k)) for k in
                     ("disturbances", "controls", "performance", "measurements") if k in arrays}
        elif path.suffix == ".json":
            if path.stat().st_size > PLANT_BYTES:
                raise PlantError(f"{path}: {path.stat().st_size / 2 ** 30:.3g} GiB, over the limit of "
                                 f"{PLANT_BYTES / 2 ** 30:.3g} GiB (synthesis.plant.PLANT_BYTES)")
            data = json.loads(path.read_text())
            arrays = {k: np.array(v, dtype=float) for k, v in data.items() if k in KEYS}
            names = {k: tuple(data[k]) for k in ("disturbances", "controls", "performance",
                                                 "measurements") if k in data}
        else:
            raise PlantError(f"{path}: unknown plant file type {path.suffix!r} (expected .npz or .json)")
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, json.JSONDecodeError) as err:
        if isinstance(err, PlantError):
            raise
        raise PlantError(f"{path}: cannot read a plant: {err or type(err).__name__}") from err
    missing = [k for k in ("A", "B1", "B2", "C1", "C2", "D11", "D12", "D21") if k not in arrays]
    if missing:
        # a zero D12 or D21 makes a singular problem: the file says so, no default does
        raise PlantError(f"{path}: missing key(s) {', '.join(missing)} "
                         f"(expected A, B1, B2, C1, C2, D11, D12, D21, and D22 unless it is zero)")
    try:
        return GeneralizedPlant.from_arrays(arrays, name=path.stem, **names)
    except (PlantError, ValueError) as err:
        raise PlantError(f"{path}: {err}") from err


def save_plant(plant: GeneralizedPlant, path: str | Path) -> Path:
    """Write a plant as ``.npz`` or ``.json``; an existing file is never overwritten."""
    path = Path(path)
    if path.exists():
        raise FileExistsError(f"{path} exists; choose another name")
    names = {k: list(getattr(plant, k)) for k in ("disturbances", "controls", "performance",
                                                  "measurements")}
    if path.suffix == ".npz":
        np.savez(path, **{k: getattr(plant, k) for k in KEYS}, **{k: np.array(v) for k, v in names.items()})
    elif path.suffix == ".json":
        path.write_text(json.dumps({**{k: getattr(plant, k).tolist() for k in KEYS}, **names}, indent=1))
    else:
        raise PlantError(f"{path}: unknown plant file type {path.suffix!r} (expected .npz or .json)")
    return path


# ---------------------------------------------------------------------------------------
# From a model
def from_system(sys: control.StateSpace, *, disturbances: Mapping[str, control.LTI | float],
                performance: Mapping[str, control.LTI | float], measurements: Sequence[str],
                controls: Sequence[str], name: str = "plant") -> GeneralizedPlant:
    """A weighted generalized plant from a named system (e.g. ``System.closed_loop()``).

    ``disturbances`` maps input names to weights W (w enters as W w: the weight is the
    disturbance's spectrum shape); ``performance`` maps output names, or control names
    for weighted control effort, to weights (z = W y). ``measurements`` are outputs and
    ``controls`` inputs of ``sys``. A weight is a SISO python-control system or a number."""
    inputs, outputs = list(sys.input_labels), list(sys.output_labels)
    for names, pool, what in ((disturbances, inputs, "input"), (controls, inputs, "input"),
                              (measurements, outputs, "output"),
                              ([p for p in performance if p not in controls], outputs, "output")):
        missing = [n for n in names if n not in pool]
        if missing:
            raise PlantError(f"no {what} named {', '.join(missing)} in {sys.name}; "
                             f"{what}s: {', '.join(pool)}")
    w_idx = [inputs.index(n) for n in disturbances]
    u_idx = [inputs.index(n) for n in controls]
    y_idx = [outputs.index(n) for n in measurements]
    # G maps [w, u] to [perf signals, y]; a control named as performance is its own output
    perf_rows_c, perf_rows_d = [], []
    nu = len(u_idx)
    for p in performance:
        if p in controls:
            perf_rows_c.append(np.zeros(sys.nstates))
            row = np.zeros(len(w_idx) + nu)
            row[len(w_idx) + list(controls).index(p)] = 1.0
            perf_rows_d.append(row)
        else:
            o = outputs.index(p)
            perf_rows_c.append(sys.C[o])
            perf_rows_d.append(sys.D[o, w_idx + u_idx])
    cols = w_idx + u_idx
    g = control.ss(sys.A, sys.B[:, cols],
                   np.vstack(perf_rows_c + [sys.C[y_idx]]),
                   np.vstack(perf_rows_d + [sys.D[np.ix_(y_idx, cols)]]))
    w_in = _block_weights(list(disturbances.values()) + [1.0] * nu)
    w_out = _block_weights(list(performance.values()) + [1.0] * len(y_idx))
    p = control.series(w_in, g, w_out)
    nw, nz = len(w_idx), len(performance)
    return GeneralizedPlant(np.asarray(p.A), p.B[:, :nw], p.B[:, nw:], p.C[:nz], p.C[nz:],
                            p.D[:nz, :nw], p.D[:nz, nw:], p.D[nz:, :nw], p.D[nz:, nw:],
                            disturbances=tuple(disturbances), controls=tuple(controls),
                            performance=tuple(performance), measurements=tuple(measurements),
                            name=name)


def _block_weights(weights: list[control.LTI | float]) -> control.StateSpace:
    blocks = [control.ss([], [], [], [[float(w)]]) if np.isscalar(w) else control.ss(w) for w in weights]
    return control.append(*blocks)


# ---------------------------------------------------------------------------------------
# Assumptions
@dataclass(frozen=True)
class Assumption:
    """One standard assumption of H-infinity / H2 synthesis and whether the plant meets it."""

    name: str
    holds: bool
    detail: str
    needed_by: str       # 'all' or 'riccati'

    def __str__(self) -> str:
        return f"{'ok  ' if self.holds else 'FAIL'} {self.name}: {self.detail} (needed by {self.needed_by})"


@dataclass(frozen=True)
class Assumptions:
    items: tuple[Assumption, ...] = field(default_factory=tuple)

    def failing(self, needed_by: str | None = None) -> list[Assumption]:
        return [a for a in self.items if not a.holds and (needed_by is None or a.needed_by == needed_by)]

    @property
    def lmi_ok(self) -> bool:
        return not self.failing("all")

    @property
    def riccati_ok(self) -> bool:
        return not self.failing()

    def __str__(self) -> str:
        return "\n".join(str(a) for a in self.items)


def require_stabilizable(plant: GeneralizedPlant) -> None:
    """Refuse a plant that no output feedback can stabilize, naming the assumption and
    the modes that fail it."""
    failing = check_assumptions(plant).failing("all")
    if failing:
        raise SynthesisError(f"{plant.name}: cannot be stabilized by output feedback: "
                             + "; ".join(str(a) for a in failing))


def _uncontrollable_modes(a: np.ndarray, b: np.ndarray, tol: float) -> list[complex]:
    """Eigenvalues with Re >= 0 that fail the PBH rank test rank [A - lI, B] = n."""
    n = a.shape[0]
    bad = []
    scale = max(np.linalg.norm(a, 2), np.linalg.norm(b, 2), 1.0)
    for lam in np.linalg.eigvals(a):
        # stable by its own damping, not by the plant's largest rate: a beam's lightly
        # damped mode (zeta 1e-7) beside a fast one is still stable
        if lam.real < -tol * max(abs(lam), 1.0):
            continue
        s = np.linalg.svd(np.hstack([a - lam * np.eye(n), b]), compute_uv=False)
        if s[-1] <= tol * scale:
            bad.append(complex(lam))
    return bad


def _axis_zero_frequencies(a, b, c, d, tol) -> list[float]:
    """Frequencies (rad/s) where [A - jwI, B; C, D] loses rank, sampled at A's eigenvalues'
    imaginary parts and zero (where such rank loss shows in practice)."""
    n = a.shape[0]
    found = []
    cand = sorted({0.0} | {abs(float(l.imag)) for l in np.linalg.eigvals(a) if abs(l.real) < 1e-8 * max(1, abs(l))})
    full = min(n + c.shape[0], n + b.shape[1])
    scale = max(np.linalg.norm(np.block([[a, b], [c, d]]), 2), 1.0)
    for w in cand:
        m = np.block([[a - 1j * w * np.eye(n), b], [c, d]])
        s = np.linalg.svd(m, compute_uv=False)
        if len(s) < full or s[full - 1] <= tol * scale:
            found.append(w)
    return found


def check_assumptions(plant: GeneralizedPlant, tol: float = 1e-9) -> Assumptions:
    """Stabilizability of (A, B2), detectability of (C2, A) (needed by every method), and
    the Riccati assumptions: D12 full column rank, D21 full row rank, no zeros of
    (A, B2, C1, D12) or (A, B1, C2, D21) on the imaginary axis."""
    a = plant.A
    n, nw, nu, nz, ny = plant.sizes
    items = []
    bad = _uncontrollable_modes(a, plant.B2, tol)
    items.append(Assumption("stabilizable (A, B2)", not bad,
                            "every unstable mode reachable from u" if not bad else
                            f"unstable modes not reachable from u: {_fmt(bad)}", "all"))
    bad = _uncontrollable_modes(a.T, plant.C2.T, tol)
    items.append(Assumption("detectable (C2, A)", not bad,
                            "every unstable mode seen by y" if not bad else
                            f"unstable modes not seen by y: {_fmt(bad)}", "all"))
    r12 = np.linalg.matrix_rank(plant.D12, tol=tol * max(1, np.linalg.norm(plant.D12))) if nz and nu else 0
    items.append(Assumption("D12 full column rank", r12 == nu,
                            f"rank {r12} of {nu} controls (every control must be penalized directly)",
                            "riccati"))
    r21 = np.linalg.matrix_rank(plant.D21, tol=tol * max(1, np.linalg.norm(plant.D21))) if nw and ny else 0
    items.append(Assumption("D21 full row rank", r21 == ny,
                            f"rank {r21} of {ny} measurements (every measurement must carry noise)",
                            "riccati"))
    z12 = _axis_zero_frequencies(a, plant.B2, plant.C1, plant.D12, tol)
    items.append(Assumption("no imaginary-axis zeros of P12", not z12,
                            "none" if not z12 else f"at {', '.join(f'{w:.4g}' for w in z12)} rad/s",
                            "riccati"))
    z21 = _axis_zero_frequencies(a, plant.B1, plant.C2, plant.D21, tol)
    items.append(Assumption("no imaginary-axis zeros of P21", not z21,
                            "none" if not z21 else f"at {', '.join(f'{w:.4g}' for w in z21)} rad/s",
                            "riccati"))
    return Assumptions(tuple(items))


def _fmt(values: list[complex]) -> str:
    return ", ".join(f"{v.real:.4g}{v.imag:+.4g}j" for v in values[:6]) + (" ..." if len(values) > 6 else "")


# ---------------------------------------------------------------------------------------
# Scaling
def balance_states(plant: GeneralizedPlant) -> tuple[GeneralizedPlant, np.ndarray]:
    """Diagonal state scaling (powers of 2, exact in floating point) that balances the
    rows and columns of [A B; C 0], as SLICOT's TB01ID does. Returns the scaled plant
    and the scaling d (x = diag(d) x_new)."""
    b = np.hstack([plant.B1, plant.B2])
    c = np.vstack([plant.C1, plant.C2])
    d = np.ones(plant.A.shape[0])
    for _ in range(30):
        a_s = plant.A * d[None, :] / d[:, None]
        off = a_s - np.diag(np.diag(a_s))
        rows = np.sqrt((off ** 2).sum(1) + ((b / d[:, None]) ** 2).sum(1))
        cols = np.sqrt((off ** 2).sum(0) + ((c * d[None, :]) ** 2).sum(0))
        ok = (rows > 0) & (cols > 0)
        step = np.ones_like(d)
        step[ok] = 2.0 ** np.round(0.5 * np.log2(rows[ok] / cols[ok]))
        if np.all(step == 1):
            break
        d *= step
    return plant.similar(np.diag(d), np.diag(1 / d)), d
