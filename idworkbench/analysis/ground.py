"""Standard ground-motion spectra: Peterson's new low and high noise models.

Source: J. Peterson, "Observations and modeling of seismic background noise", USGS
Open-File Report 93-322 (1993), as pygwinc 0.6.2 transcribes them: tables of the acceleration power spectral density in
dB re 1 (m/s^2)^2/Hz as P = A + B log10(T) on bands of the period T (s). Converted here
to a displacement ASD (m/rtHz): 10^(P / 20) / (2 pi f)^2. The NLNM is the quietest
ground seen on the global network; a quiet gravitational-wave site is a few times above
it (pygwinc's aLIGO BSC-ISI model takes 10 x NLNM).
"""

from __future__ import annotations

import numpy as np

# (period at the start of the band (s), A, B); the last period closes the table.
_NLNM = np.array([
    [0.10, -162.36, 5.64], [0.17, -166.70, 0.00], [0.40, -170.00, -8.30], [0.80, -166.40, 28.90],
    [1.24, -168.60, 52.48], [2.40, -159.98, 29.81], [4.30, -141.10, 0.00], [5.00, -71.36, -99.77],
    [6.00, -97.26, -66.49], [10.00, -132.18, -31.57], [12.00, -205.27, 36.16], [15.60, -37.65, -104.33],
    [21.90, -114.37, -47.10], [31.60, -160.58, -16.28], [45.00, -187.50, 0.00], [70.00, -216.47, 15.70],
    [101.00, -185.00, 0.00], [154.00, -168.34, -7.61], [328.00, -217.43, 11.90], [600.00, -258.28, 26.60],
    [10000.0, -346.88, 48.75]])
_NLNM_END = 100000.0
_NHNM = np.array([
    [0.10, -108.73, -17.23], [0.22, -150.34, -80.50], [0.32, -122.31, -23.87], [0.80, -116.85, 32.51],
    [3.80, -108.48, 18.08], [4.60, -74.66, -32.95], [6.30, 0.66, -127.18], [7.90, -93.37, -22.42],
    [15.40, 73.54, -162.98], [20.00, -151.52, 10.01], [354.0, -206.66, 31.63]])
_NHNM_END = 100000.0

MODELS = ("peterson_low", "peterson_high")


def ground_displacement_asd(name: str, freq_hz) -> np.ndarray:
    """Ground displacement ASD (m/rtHz) of a standard model, ``peterson_low`` (NLNM) or
    ``peterson_high`` (NHNM), at ``freq_hz``: defined from 1e-5 Hz to 10 Hz; above
    10 Hz the first band's law is extended (Peterson's tables stop at 0.1 s)."""
    table, end = {"peterson_low": (_NLNM, _NLNM_END), "peterson_high": (_NHNM, _NHNM_END)}[name]
    period = np.minimum(1.0 / np.asarray(freq_hz, dtype=float), end)
    band = np.clip(np.searchsorted(table[:, 0], period, side="right") - 1, 0, len(table) - 1)
    acceleration = 10.0 ** ((table[band, 1] + table[band, 2] * np.log10(period)) / 20.0)
    return acceleration / (2 * np.pi / period) ** 2
