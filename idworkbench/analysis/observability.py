"""Controllability and observability of each mode from each actuator and sensor group.

The seed asks that "all states of the system are observable and controllable". For
each mode r of the open loop (eigenvalue lambda, right eigenvector v normalized to
unit modal mass, left eigenvector w with w' v = 1):

- PBH test: the mode is uncontrollable from a group G exactly when w' B_G = 0, and
  unobservable from H when C_H v = 0. The decision is made on the angle
  |w' B_G| / (|w| |B_G|) (and |C_H v| / (|C_H| |v|)), which does not depend on how the
  eigenvector or the drives are scaled: below ``rank_tol`` it is rank deficient.
- Strength: the modal force |w' B_G| and modal displacement |C_H v| of a unit-modal-mass
  mode, relative to the best-controlled (best-observed) mode of the same group, so a
  group's own units cancel; below ``weak`` the mode is called weakly controllable
  (observable) from that group.

Groups are the model's banks, and every sensor or actuator that is in no bank.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..system.signals import System

RANK_TOL = 1e-8
WEAK = 1e-3


@dataclass(frozen=True)
class ModeReach:
    index: int
    frequency_hz: float
    damping_ratio: float
    dof: str
    controllability: dict[str, float]      # group -> strength relative to the group's best mode
    observability: dict[str, float]
    uncontrollable_from: list[str]         # PBH rank decisions, group by group
    unobservable_from: list[str]
    controllable: bool                     # by all actuators together (PBH)
    observable: bool                       # by all sensors together


@dataclass(frozen=True)
class Reachability:
    modes: list[ModeReach]
    actuator_groups: dict[str, list[str]]
    sensor_groups: dict[str, list[str]]
    weak: float

    def problems(self) -> list[str]:
        out = []
        for m in self.modes:
            label = f"mode {m.index} ({m.frequency_hz:.4g} Hz, {m.dof})"
            if not m.controllable:
                out.append(f"{label} is not controllable, not even by all actuators together")
            elif all(v < self.weak for v in m.controllability.values()):
                out.append(f"{label} is only weakly controllable (best {max(m.controllability.values()):.2g} "
                           f"of the best-controlled mode, from {max(m.controllability, key=m.controllability.get)})")
            if not m.observable:
                out.append(f"{label} is not observable, not even by all sensors together")
            elif all(v < self.weak for v in m.observability.values()):
                out.append(f"{label} is only weakly observable (best {max(m.observability.values()):.2g}, "
                           f"from {max(m.observability, key=m.observability.get)})")
        return out

    @property
    def all_controllable_and_observable(self) -> bool:
        return not self.problems()

    def answer(self) -> str:
        if self.all_controllable_and_observable:
            return (f"all {len(self.modes)} modes are controllable and observable "
                    f"(each from at least one group at {self.weak:g} of its best mode or more)")
        return "not every mode is controllable and observable:\n  " + "\n  ".join(self.problems())

    def to_dict(self) -> dict:
        return {"all_controllable_and_observable": self.all_controllable_and_observable,
                "answer": self.answer(), "actuator_groups": self.actuator_groups,
                "sensor_groups": self.sensor_groups,
                "modes": [{"index": m.index, "frequency_hz": m.frequency_hz, "damping_ratio": m.damping_ratio,
                           "dof": m.dof, "controllability": m.controllability, "observability": m.observability,
                           "uncontrollable_from": m.uncontrollable_from, "unobservable_from": m.unobservable_from,
                           "controllable": m.controllable, "observable": m.observable}
                          for m in self.modes]}

    def __str__(self) -> str:
        a, s = list(self.actuator_groups), list(self.sensor_groups)
        head = f"{'mode':>4} {'f (Hz)':>9} {'dof':>10} | " + " ".join(f"{g[:9]:>9}" for g in a) + " | " + \
               " ".join(f"{g[:9]:>9}" for g in s)
        lines = ["controllability (by actuator group) | observability (by sensor group), "
                 "relative to each group's best mode", head]
        for m in self.modes:
            lines.append(f"{m.index:>4} {m.frequency_hz:>9.4g} {m.dof:>10} | "
                         + " ".join(f"{m.controllability[g]:>9.2g}" for g in a) + " | "
                         + " ".join(f"{m.observability[g]:>9.2g}" for g in s))
        return "\n".join(lines + [self.answer()])


def _groups(system: System, kind: str) -> dict[str, list[str]]:
    members = system.actuators if kind == "actuators" else system.sensors
    groups = {b.name: list(b.members) for b in system.banks.values() if b.kind == kind}
    banked = {m for g in groups.values() for m in g}
    groups.update({n: [n] for n in members if n not in banked})
    return groups


def _clusters(lam: np.ndarray, rtol: float = 1e-6) -> list[list[int]]:
    groups: list[list[int]] = []
    for i, l in enumerate(lam):
        for g in groups:
            if abs(lam[g[0]] - l) <= rtol * max(abs(l), 1e-300):
                g.append(i)
                break
        else:
            groups.append([i])
    return groups


def reachability(system: System, *, rank_tol: float = RANK_TOL, weak: float = WEAK) -> Reachability:
    """Per mode of the mechanics, controllability from each actuator group and
    observability from each sensor group (open loop, transducer dynamics included)."""
    sys = system.open_loop
    mech = system.mechanics
    n = len(mech.dofs)
    lam, vr = scipy.linalg.eig(sys.A)
    # left eigenvectors as the rows of V^-1: biorthogonal to the right ones even inside a
    # degenerate pair (x and y of a symmetric platform), where eig's own need not be
    vl = np.linalg.inv(vr).conj().T
    keep = (lam.imag >= 0) & (np.sum(np.abs(vr[:2 * n]) ** 2, 0) > 0.5 * np.sum(np.abs(vr) ** 2, 0))
    lam, vr, vl = lam[keep], vr[:, keep], vl[:, keep]
    order = np.argsort(np.abs(lam))
    lam, vr, vl = lam[order], vr[:, order], vl[:, order]
    modes = system.modes(closed=False)
    inputs, outputs = list(sys.input_labels), list(sys.output_labels)
    act, sen = _groups(system, "actuators"), _groups(system, "sensors")
    b = {g: sys.B[:, [inputs.index(m) for m in ms]] for g, ms in act.items()}
    c = {g: sys.C[[outputs.index(m) for m in ms]] for g, ms in sen.items()}
    # modes of (nearly) one frequency are judged together: the PBH rank of their
    # eigenspace, and each mode's strength as the cluster's best direction
    clusters = _clusters(lam)
    strength_c = {g: np.zeros(len(lam)) for g in act}
    strength_o = {g: np.zeros(len(lam)) for g in sen}
    pbh_c, pbh_o = [[] for _ in lam], [[] for _ in lam]
    all_c, all_o = [True] * len(lam), [True] * len(lam)
    for members in clusters:
        v = vr[:, members].copy()
        for k in range(len(members)):         # unit modal mass
            pos = v[:n, k]
            v[:, k] /= np.sqrt(abs(np.conj(pos) @ mech.mass @ pos))
        w = np.zeros_like(v)
        for k, r in enumerate(members):
            w[:, k] = vl[:, r] / np.conj(np.conj(vl[:, r]) @ v[:, k])     # w' v = 1
        m = len(members)
        for g, bg in b.items():
            sv = np.linalg.svd(np.conj(w).T @ bg, compute_uv=False)
            rank_ok = bool(len(sv) >= m and sv[m - 1] > rank_tol * np.linalg.norm(w, 2) * np.linalg.norm(bg, 2))
            for r in members:
                strength_c[g][r] = sv[0]
                if not rank_ok:
                    pbh_c[r].append(g)
        for g, cg in c.items():
            sv = np.linalg.svd(cg @ v, compute_uv=False)
            rank_ok = len(sv) >= m and sv[m - 1] > rank_tol * np.linalg.norm(v, 2) * np.linalg.norm(cg, 2)
            for r in members:
                strength_o[g][r] = sv[0]
                if not rank_ok:
                    pbh_o[r].append(g)
        # all groups together: a degenerate pair needs two independent inputs, which
        # one actuator alone cannot give but the set can
        b_all, c_all = np.hstack(list(b.values())), np.vstack(list(c.values()))
        for mat, side, flags in ((np.conj(w).T @ b_all, (w, b_all), all_c), (c_all @ v, (v, c_all), all_o)):
            sv = np.linalg.svd(mat, compute_uv=False)
            ok = len(sv) >= m and sv[m - 1] > rank_tol * np.linalg.norm(side[0], 2) * np.linalg.norm(side[1], 2)
            for r in members:
                flags[r] = bool(ok)
    rel = lambda d: {g: v / max(v.max(), 1e-300) for g, v in d.items()}
    rc, ro = rel(strength_c), rel(strength_o)
    out = []
    for r in range(len(lam)):
        i = int(np.argmin(np.abs(modes.frequency_hz - np.abs(lam[r]) / (2 * np.pi))))
        out.append(ModeReach(r + 1, float(np.abs(lam[r]) / (2 * np.pi)), float(-lam[r].real / abs(lam[r])),
                             modes.dominant[i], {g: float(v[r]) for g, v in rc.items()},
                             {g: float(v[r]) for g, v in ro.items()}, pbh_c[r], pbh_o[r],
                             all_c[r], all_o[r]))
    return Reachability(out, act, sen, weak)
