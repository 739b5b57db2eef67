"""Optimal complementary filters (issue 32): against KAGRA's kontrol on two sensors,
against the pointwise limit and nested pairs on three, complementary to rounding, and
from the command line."""

from __future__ import annotations

import itertools
import json
import re

import control
import numpy as np
import pytest

from idworkbench.app.cli import main
from idworkbench.errors import ModelError
from idworkbench.model.filters import Filter
from idworkbench.system.blends import _norm, noise_limit, optimal_blend, sensor_correction

# ASD models (units / sqrt(Hz)): a relative position sensor, flat; a geophone, 1e-8 at DC
# falling as f^-2 from 0.01 Hz to 1e-12 above 1 Hz; a broadband seismometer, 1e-9 at DC
# falling from 2 mHz to 4e-13 above 0.1 Hz
POS = Filter(1e-10)
GEO = Filter(1e-8, (1.0, 1.0), (0.01, 0.01))
T240 = Filter(1e-9, (0.1, 0.1), (0.002, 0.002))
F = np.logspace(-4, 4, 1601)


def kontrol_hinf(noise1, noise2):
    """kontrol's H-infinity complementary filters for the two noise models, judged by
    our norm of the blended noise."""
    kontrol = pytest.importorskip("kontrol")
    n1, n2 = (control.tf(*n.polynomials()) for n in (noise1, noise2))
    h1, h2 = kontrol.complementary_filter.synthesis.hinfcomplementary(n1, n2)
    return _norm([control.ss(h1), control.ss(h2)], [control.ss(n1), control.ss(n2)], "hinf")


@pytest.mark.parametrize("pair", [("pos", "geo"), ("geo", "t240")])
def test_two_sensor_hinf_blends_match_or_beat_kontrol(pair):
    """The same noise models through kontrol's Riccati synthesis (python-control's
    hinfsyn): ours is at least as good in its peak, to 0.1 %, and no better than the
    pointwise limit no blend beats (measured 1.001e-10 against kontrol's 1.488e-10 and a
    limit of 1.000e-10; 9.95e-10 against 1.00e-09). (With a frequency weight on both
    noises, kontrol's call did not return in 600 s.)"""
    models = {"pos": POS, "geo": GEO, "t240": T240}
    noises = {name: models[name] for name in pair}
    blend = optimal_blend(noises, objective="hinf")
    theirs = kontrol_hinf(*noises.values())
    print(f"{pair}: ours {blend.achieved:.5g}, kontrol {theirs:.5g}, limit {blend.limit:.5g}")
    assert blend.achieved <= 1.001 * theirs and blend.limit * (1 - 1e-6) <= blend.achieved
    assert blend.complementarity_error(F) < 1e-9
    assert all(np.all(np.linalg.eigvals(h.A).real < 0) for h in blend.filters)
    peak = np.max(blend.blended_asd(np.logspace(-8, 4, 2401)))    # the norm is the blended ASD's peak (here at DC)
    assert peak == pytest.approx(blend.achieved, rel=2e-3)


def nested(first: tuple[str, str], third: str, noises: dict) -> float:
    """Blend two sensors optimally, then blend that pair's blended noise with the third."""
    pair = optimal_blend({n: noises[n] for n in first}, objective="hinf")
    return optimal_blend({"pair": pair.blended_noise(), third: noises[third]}, objective="hinf").achieved


@pytest.mark.parametrize("pair", [("pos", "geo"), ("geo", "t240")])
def test_two_sensor_h2_blends_beat_kontrol_in_the_band(pair):
    """kontrol's H2 complementary filters (python-control's h2syn on the two noises,
    the whole frequency axis) judged in the band's H2 objective (0.05-5 Hz) that ours
    minimize: ours are lower (measured: 5.639e-11 against 7.344e-11 for position and
    geophone, 1.4364e-12 against 1.4925e-12 for geophone and seismometer), and above
    what no blend beats."""
    kontrol = pytest.importorskip("kontrol")
    from idworkbench.system.blends import _band_pass
    noises = {"pos": POS, "geo": GEO, "t240": T240}
    n1, n2 = (control.tf(*noises[name].polynomials()) for name in pair)
    h1, h2 = kontrol.complementary_filter.synthesis.h2complementary(n1, n2)
    band = _band_pass((0.05, 5.0))
    theirs = _norm([control.ss(h1), control.ss(h2)], [band * control.ss(n1), band * control.ss(n2)], "h2")
    ours = optimal_blend({name: noises[name] for name in pair}, objective="h2", band_hz=(0.05, 5.0))
    print(f"{pair}: ours {ours.achieved:.5g}, kontrol {theirs:.5g}, limit {ours.limit:.5g}")
    assert ours.limit < ours.achieved < theirs


def test_three_sensors_reach_the_limit_no_nested_pair_beats():
    """Position sensor, geophone and seismometer at once (kontrol designs pairs only):
    the three-sensor design reaches the pointwise limit to 0.3 % (its rms the least
    within 0.1 % of the least peak) and is no worse than any pair blended twice, to
    0.2 % (measured: 9.96e-11 against a limit of 9.95e-11: on these noises the peak is
    where one pair decides, so three sensors gain nothing over the best nesting)."""
    noises = {name: n.statespace() for name, n in (("pos", POS), ("geo", GEO), ("t240", T240))}
    three = optimal_blend(noises, objective="hinf")
    pairs = {(a, b, c): nested((a, b), c, noises) for a, b, c in itertools.permutations(noises) if a < b}
    print(f"three {three.achieved:.5g}, nested {pairs}, limit {three.limit:.5g}")
    assert three.achieved <= 1.003 * three.limit and three.achieved <= 1.002 * min(pairs.values())
    assert three.complementarity_error(F) < 1e-9 and len(three.filters) == 3


# three sensors each best in a band of its own: the position sensor below 5 mHz, a
# seismometer whose noise rises again above 1 Hz, then a geophone flat at 1.1e-13 above
# 3 Hz; and a weight on the blended noise, the inverse of what the three allow at once,
# fitted by eye (the weighted limit lies between 1.0 and 2.6 at every frequency)
GEO_HF = Filter(1e-8, (3.0, 3.0), (0.01, 0.01))
T240_HF = Filter(1e-9, (0.1, 0.1, 1.0), (0.002, 0.002, 100.0))
FLAT = Filter(1e10, (0.004, 0.004, 1.0), (0.06, 0.06, 4.0))


def test_three_sensors_at_once_beat_every_pair_blended_twice():
    """Asked to stay nearest what the sensors allow at every frequency (the weight
    FLAT), three sensors blended at once reach 3.34 (limit 2.56; the synthesis by LMIs
    that this design replaced reached 3.31). Each pair blended optimally first leaves the third sensor a
    blend whose pointwise limit, which no second blend beats, is already 4.95 (geophone
    and seismometer first), 104 or 115 (measured; the best nesting designed in full
    reaches 5.17). Unweighted, the peak is
    the position sensor's at DC, which any blend reaches: nesting loses nothing there
    (the test above)."""
    from idworkbench.system.blends import _blended
    noises = {"pos": POS.statespace(), "geo": GEO_HF.statespace(), "t240": T240_HF.statespace()}
    three = optimal_blend(noises, objective="hinf", weight=FLAT)
    assert three.limit < three.achieved < 3.4 and three.method.startswith("convex design")
    assert three.complementarity_error(F) < 1e-9
    w = FLAT.statespace()
    nested = {}
    for third in noises:
        first = {n: noises[n] for n in noises if n != third}
        pair = optimal_blend(first, objective="hinf", weight=FLAT)
        nested[third] = noise_limit([w * _blended(pair.filters, list(first.values())), w * noises[third]], "hinf")
    print(f"three at once {three.achieved:.4g} (limit {three.limit:.4g}); nested limits {nested}")
    assert three.achieved < 0.8 * min(nested.values())
    nestings = [v for k, v in three.baselines.items() if k.endswith("blended first")]      # designed in full
    assert len(nestings) == 3 and three.achieved <= 1.1 * min(nestings)


def test_the_sensor_that_passes_at_high_frequency_is_found_whatever_the_order():
    """The last filter of the synthesis is 1 - (the others), which roll off: the sensor
    least noisy at high frequency must take it. Given the geophone first, a weighted
    geophone / seismometer pair had come out 36 times its limit (360 against 9.95)."""
    for order in (("geo", "t240"), ("t240", "geo")):
        noises = {"geo": GEO_HF, "t240": T240_HF}
        blend = optimal_blend({n: noises[n] for n in order}, objective="hinf", weight=FLAT)
        assert blend.sensors == order and blend.achieved < 1.01 * blend.limit
        assert abs(blend.response([1e3])[order.index("geo"), 0]) == pytest.approx(1, abs=1e-3)


def test_an_h2_blend_is_judged_by_its_own_spectrum():
    """H2 in a band (0.05-5 Hz): the blend's own H2 norm, from its filters (integrated
    over frequency, unchanged by a ten times denser grid), is above what no blend beats
    (the pointwise, non-causal limit). The Lyapunov equation of the blended noise is no
    check: its poles span five decades, and realizations of the same filters had given
    5.52e-11 and 5.77e-11 for the 5.639e-11 both grids gave."""
    blend = optimal_blend({"pos": POS, "geo": GEO}, objective="h2", band_hz=(0.05, 5.0))
    assert blend.limit < blend.achieved
    f = np.logspace(-8, 6, 200001)
    assert np.sqrt(2 * np.trapezoid(blend.blended_asd(f) ** 2, f)) == pytest.approx(blend.achieved, rel=1e-5)
    assert blend.complementarity_error(F) < 1e-9
    assert blend.limit == pytest.approx(noise_limit(blend.noises, "h2"))


def test_a_three_sensor_h2_blend_is_judged_by_its_own_spectrum():
    """Three sensors in H2 over 0.01-10 Hz: 4.72e-12 against a limit of 4.28e-12,
    integrated over the blended ASD and unchanged by a ten times denser grid. The
    Lyapunov equation of the 40-state blended noise (nearly cancelling poles) gives
    2.4e-11 on this realization and 6.9e-12 on a minimal one: it had been the
    'achieved' figure. Measured, not asserted: the pointwise limit of the best nesting
    (geophone and seismometer, then the position sensor) is 4.32e-12, below the
    three-sensor result, so here three sensors at once are not shown to beat nesting."""
    raw = {name: n.statespace() for name, n in (("pos", POS), ("geo", GEO), ("t240", T240))}
    three = optimal_blend(raw, objective="h2", band_hz=(0.01, 10.0))
    assert three.limit < three.achieved < 1.15 * three.limit
    f = np.logspace(-8, 6, 200001)
    assert np.sqrt(2 * np.trapezoid(three.blended_asd(f) ** 2, f)) == pytest.approx(three.achieved, rel=1e-5)


@pytest.mark.parametrize("call, said", [
    (lambda: optimal_blend({"pos": POS}), "1 sensor(s): a blend needs two or more"),
    (lambda: optimal_blend({"pos": POS, "geo": GEO}, objective="h2"),
     "an h2 blend over all frequencies needs the sensor least noisy at high frequency (geo) to fall there"),
    (lambda: optimal_blend({"pos": POS, "geo": GEO}, objective="hinf", band_hz=(1, 2)), "with objective = 'h2'"),
    (lambda: optimal_blend({"pos": POS, "geo": GEO}, peak_factor=0.9), "peak_factor 0.9"),
    (lambda: optimal_blend({"pos": POS, "geo": GEO}, peak_factor=True), "peak_factor True"),
    (lambda: optimal_blend({"pos": POS, "geo": GEO}, objective="rms"), "objective 'rms'"),
    (lambda: optimal_blend({"pos": POS, "geo": Filter(1.0, (1.0,))}), "more zeros than poles"),
    (lambda: optimal_blend({"pos": POS, "geo": Filter(1.0, (), (0.0,))}), "poles with Re >= 0"),
    # an ASD is positive, finite and within a solver's range of its partner (each had been a LinAlgError)
    (lambda: optimal_blend({"pos": POS, "geo": Filter(-1e-8, (), (1.0,))}), "sensors.geo.noise has gain -1e-08"),
    (lambda: optimal_blend({"pos": POS, "geo": Filter(0.0, (), (1.0,))}), "sensors.geo.noise has gain 0"),
    (lambda: optimal_blend({"pos": POS, "geo": Filter(1e200, (), (1.0,))}), "sensors.geo.noise peaks at 1e+200"),
    (lambda: optimal_blend({"pos": POS, "geo": Filter(1e-300, (), (1.0,))}), "sensors.geo.noise peaks at 1e-300"),
    (lambda: optimal_blend({"pos": Filter(1e-25, (), (1.0,)), "geo": Filter(1e-9, (), (1e-3,))}),
     "times as noisy as pos at every frequency"),
    (lambda: sensor_correction(Filter(1e-7, (), (0.1,)), Filter(1e-9, (1.0,), (0.01, 0.01)), tilt=Filter(0.0)),
     "sensors.seismometer.tilt has gain 0"),
])
def test_blends_that_cannot_be(call, said):
    with pytest.raises(ModelError, match=re.escape(said)):
        call()


def test_flat_noises_blend_as_constants_weighed_by_their_power():
    """Noises with no shape (a measured floor, flat): the best blend is constant, the
    inverse-power weighting, at the pointwise limit (it had been a reshape error)."""
    blend = optimal_blend({"a": Filter(1e-9), "b": Filter(3e-9)})
    assert blend.order == 0 and blend.response([1.0])[:, 0].real == pytest.approx([0.9, 0.1])
    assert blend.achieved == pytest.approx(blend.limit, rel=1e-9) == pytest.approx(1e-9 * 3 / np.sqrt(10))


def test_the_command_line_designs_from_a_spec(tmp_path, capsys):
    spec = tmp_path / "blend.toml"
    spec.write_text('objective = "hinf"\n[sensors.pos]\nnoise = { gain = 1e-10 }\n'
                    '[sensors.geo]\nnoise = { gain = 1e-8, zeros_hz = [1, 1], poles_hz = [0.01, 0.01] }\n')
    assert main(["blend", str(spec), "--json", "--plot", str(tmp_path / "blend.png")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert (tmp_path / "blend.png").stat().st_size > 10_000
    assert set(out["filters"]) == {"pos", "geo"} and out["complementarity_error"] < 1e-9
    f = np.logspace(-3, 3, 61)
    s = 2j * np.pi * f
    total = sum(np.polyval(h["num"], s) / np.polyval(h["den"], s) for h in out["filters"].values())
    assert np.max(np.abs(total - 1)) < 1e-9
    # the model-file form gives the same filter back
    pos = out["filters"]["pos"]
    again = Filter(pos["gain"], tuple(pos["zeros_hz"]), tuple(pos["poles_hz"]),
                   tuple(map(tuple, pos["resonant_zeros"])), tuple(map(tuple, pos["resonant_poles"])))
    np.testing.assert_allclose(again.response(f), np.polyval(pos["num"], s) / np.polyval(pos["den"], s), rtol=1e-6)
    spec.write_text('objective = "hinf"\n[sensors.pos]\nnoise = { gain = 1e-10 }\n')
    assert main(["blend", str(spec)]) == 2
    assert "at 'sensors': needs two or more sensors" in capsys.readouterr().err
    # the default objective is 'mixed', its peak factor a spec's to set, and checked where it is written
    two = ('[sensors.pos]\nnoise = { gain = 1e-10 }\n'
           '[sensors.geo]\nnoise = { gain = 1e-8, zeros_hz = [1, 1], poles_hz = [0.01, 0.01] }\n')
    spec.write_text(two)
    assert main(["blend", str(spec), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["objective"] == "mixed" and out["peak"] <= 1.05 * 1e-10 and out["rms"] < out["baselines"]["pos alone"]
    spec.write_text("peak_factor = 0.5\n" + two)
    assert main(["blend", str(spec)]) == 2
    assert "blend.toml at 'peak_factor': peak_factor 0.5" in capsys.readouterr().err


FOTON_BAND = np.logspace(-3, np.log10(16384 / 10), 400)     # Hz, 1 mHz to fs / 10


def foton_responses(blend, path, capfd, checked=None) -> dict:
    """The blend exported to Foton and loaded by python-foton, which must say nothing:
    each sensor's discrete filter's response over FOTON_BAND, after checking those
    ``checked`` (default all) are within 1 % and 1 deg of the continuous ones wherever
    those pass more than 1e-6."""
    foton = pytest.importorskip("foton")
    written = blend.export("foton", path, prefix="ISI")
    assert written["elements"] == len(blend.sensors)
    capfd.readouterr()
    file = foton.FilterFile(str(path))
    assert file.valid()
    printed = capfd.readouterr()
    assert printed.out == "" and printed.err == "", printed
    out = {}
    for name, h in zip(blend.sensors, blend.response(FOTON_BAND)):
        fotons = foton.FilterDesign(file[f"ISI_BLEND_{name.upper()}"][0].design, 16384).freqresp(FOTON_BAND)
        passed = (np.abs(h) > 1e-6) & (checked is None or name in checked)
        assert np.abs(np.abs(fotons / h) - 1)[passed].max(initial=0) < 0.01, name
        assert np.abs(np.degrees(np.angle(fotons / h)))[passed].max(initial=0) < 1.0, name
        out[name] = fotons
    return out


def test_a_blend_exported_to_foton_reads_back_as_designed(tmp_path, capfd):
    """LIGO's Foton library (python-foton) loads the exported blend without a message:
    one module per sensor, each design within 1 % and 1 deg of the continuous filter
    from 1 mHz to fs / 10 wherever the filter passes more than 1e-6, and the discrete
    filters still sum to one to 1e-4 (1.4e-5 measured; the bilinear transform's warping is all that
    separates them); the file is never overwritten."""
    blend = optimal_blend({"pos": POS, "geo": GEO}, objective="hinf")
    path = tmp_path / "blend.txt"
    total = sum(foton_responses(blend, path, capfd).values())
    print(f"discrete blend: |sum - 1| up to {np.abs(total - 1).max():.2g}")
    assert np.abs(total - 1).max() < 1e-4
    with pytest.raises(FileExistsError):
        blend.export("foton", path)


def test_a_sensor_correction_exported_to_foton_reads_back_as_designed(tmp_path, capfd):
    """The correction filter H (with the tilt's roll-off at 1 mHz), the one applied,
    and its complement 1 - H, written to Foton as a blend is, read back as designed
    (the checks above). (The synthesis by LMIs had put the complement's poles near
    1 mHz, where at 16384 Hz they sit within 4e-7 of z = 1: 13 % off below 10 mHz.)"""
    from idworkbench.system.blends import sensor_correction
    foton_responses(sensor_correction(GROUND, SEISMOMETER, tilt=TILT), tmp_path / "sc.txt", capfd)


def test_the_command_line_exports_a_blend(tmp_path, capsys):
    spec = tmp_path / "blend.toml"
    spec.write_text('objective = "hinf"\n[sensors.pos]\nnoise = { gain = 1e-10 }\n'
                    '[sensors.geo]\nnoise = { gain = 1e-8, zeros_hz = [1, 1], poles_hz = [0.01, 0.01] }\n')
    assert main(["blend", str(spec), "--json", "--export", "json", "--out", str(tmp_path / "b.json")]) == 0
    out = json.loads(capsys.readouterr().out)
    written = json.loads((tmp_path / "b.json").read_text())
    assert out["export"]["file"] == str(tmp_path / "b.json")
    assert written["inputs"] == ["pos", "geo"] and written["outputs"] == ["blend"]
    assert written["design"]["achieved"] == out["achieved"]
    with pytest.raises(SystemExit):
        main(["blend", str(spec), "--export", "foton"])
    # sensors "a-b" and "a_b" would be one Foton module twice: refused, nothing written
    spec.write_text('[sensors."a-b"]\nnoise = { gain = 1e-9, zeros_hz = [1], poles_hz = [100] }\n'
                    '[sensors.a_b]\nnoise = { gain = 1e-9, poles_hz = [1] }\n')
    assert main(["blend", str(spec), "--export", "foton", "--out", str(tmp_path / "b.txt")]) != 0
    assert "would both be the Foton module BLEND_BLEND_A_B" in capsys.readouterr().err
    assert not (tmp_path / "b.txt").exists()


# sensor correction: a microseism-like ground (m / sqrt(Hz): 3e-7 at DC, a Q = 2 peak at
# 0.15 Hz, falling as f^-4 above it), a T240-like seismometer in displacement (its noise
# rising as f^-2 below 30 mHz), and ground tilt read as g theta / w^2
GROUND = Filter(3e-7, (), (1.0, 1.0), (), ((0.15, 2.0),))
BAND = (0.01, 10.0)
SEISMOMETER = Filter(1e-6, (0.03, 0.03), (0.001, 0.001))
TILT = Filter(1e-10)


def test_sensor_correction_beats_none_and_full_and_rolls_off_for_tilt():
    """The corrected position sensor's ground residual (1 - H) ground + H (seismometer
    + tilt), H2 over 0.01-10 Hz: below the ground itself (no correction, 10 x lower) and the
    seismometer with its tilt (H = 1), within 2 x of what no filter beats; H never amplifies
    the seismometer by more than 1.3 in the band; the tilt makes H roll off lower in
    frequency (0.54 at 3 mHz against 0.96 without, measured)."""
    from idworkbench.system.blends import GRID_HZ, _asd, _h2_on_grid, sensor_correction, tilt_noise
    plain = sensor_correction(GROUND, SEISMOMETER, band_hz=BAND)
    tilted = sensor_correction(GROUND, SEISMOMETER, tilt=TILT, band_hz=BAND)
    band = tilted.noises        # ground and seismometer, band-passed as the objective weighs them
    for blend in (plain, tilted):
        assert blend.sensors == ("ground", "seismometer") and blend.objective == "h2"
        assert blend.complementarity_error() < 1e-9
        assert blend.limit < blend.achieved < 2 * blend.limit
    none, full = (_h2_on_grid(_asd(n, GRID_HZ) ** 2, GRID_HZ) for n in band)
    assert tilted.achieved < 0.9 * full and tilted.achieved < 0.2 * none   # measured 2.77e-8, 3.37e-8, 2.82e-7
    inside = np.logspace(-2, 1, 301)
    assert np.abs(tilted.response(inside)[1]).max() < 1.3
    h_plain, h_tilted = (np.abs(b.response([0.003])[1, 0]) for b in (plain, tilted))
    assert h_tilted < 0.7 * h_plain
    # the tilt's reading: g theta / w^2 at 0.1 Hz
    assert _asd(tilt_noise(TILT), [0.1])[0] == pytest.approx(9.81e-10 / (2 * np.pi * 0.1) ** 2, rel=1e-3)


def test_sensor_correction_over_all_frequencies_rolls_off_at_both_ends():
    """The default objective, H2 over every frequency (the ground falls, so it is
    finite): H passes the seismometer where it beats the ground and its tilt (0.1-0.3
    Hz, within 10 %; at most 1.4) and rolls off on both sides, where the band's design
    passes more (measured: |H| 0.021 at 1 mHz and 0.025 at 100 Hz, against 0.89 and 0.65
    for the band's; 0.93 and 1.4 for the band's design by LMIs, which this design
    replaced, free of the cap at the noisiest sensor). It beats
    no correction and full correction over all frequencies (7.7e-8 against 2.85e-7 and
    1.1e-6, limit 4.26e-8)."""
    from idworkbench.system.blends import GRID_HZ, _asd, _h2_on_grid, sensor_correction
    every = sensor_correction(GROUND, SEISMOMETER, tilt=TILT)
    banded = sensor_correction(GROUND, SEISMOMETER, tilt=TILT, band_hz=BAND)
    assert every.band_hz is None and every.limit < every.achieved
    none, full = (_h2_on_grid(_asd(n, GRID_HZ) ** 2, GRID_HZ) for n in every.noises)
    assert every.achieved < 0.5 * none and every.achieved < 0.1 * full
    h_every, h_banded = (np.abs(b.response([1e-3, 0.1, 0.3, 100.0])[1]) for b in (every, banded))
    assert h_every[0] < 0.05 and h_every[3] < 0.05 and np.all(np.abs(h_every[1:3] - 1) < 0.1)
    assert np.abs(every.response(np.logspace(-3, 3, 601))[1]).max() < 1.4       # 1.32 near 1 Hz
    assert h_banded[0] > 0.5 and h_banded[3] > 10 * h_every[3]


def test_an_h_infinity_sensor_correction_amplifies_where_the_ground_is_small():
    """The known failure of the peak objective, kept as a test: the H-infinity H is
    fixed only at the corrected noise's peak, and passes the seismometer 5 times or
    more around 1-3 Hz (measured 7.7 at 1 Hz and 13.7 at 3 Hz, with the least rms
    within 0.1 % of the least peak; 18.9 at 1 Hz without it), where the ground is
    already small: the default objective, 'mixed', is the one to use."""
    from idworkbench.system.blends import sensor_correction
    peak = sensor_correction(GROUND, SEISMOMETER, tilt=TILT, objective="hinf")
    assert peak.limit <= peak.achieved <= 1.5 * peak.limit
    assert np.abs(peak.response([1.0, 3.0])[1]).min() > 5


def test_the_command_line_designs_a_sensor_correction_with_tilt(tmp_path, capsys):
    spec = tmp_path / "correction.toml"
    spec.write_text('objective = "hinf"\n'
                    '[sensors.ground]\nnoise = { gain = 3e-7, poles_hz = [1, 1], resonant_poles = [[0.15, 2]] }\n'
                    '[sensors.seismometer]\nnoise = { gain = 1e-6, zeros_hz = [0.03, 0.03], poles_hz = [0.001, 0.001] }\n'
                    'tilt = { gain = 1e-10 }\n')
    assert main(["blend", str(spec), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result["filters"]) == {"ground", "seismometer"}
    from idworkbench.system.blends import sensor_correction
    direct = sensor_correction(GROUND, SEISMOMETER, tilt=TILT, objective="hinf")
    assert result["achieved"] == pytest.approx(direct.achieved, rel=1e-6)
    spec.write_text(spec.read_text().replace("tilt = { gain = 1e-10 }", "tilt = { gain = -1 }"))
    assert main(["blend", str(spec)]) == 2
    assert "sensors.seismometer.tilt" in capsys.readouterr().err


def test_a_smooth_noise_is_fitted_to_its_filter():
    """Measured ASDs (3000 lines, 1 mHz-30 Hz, 5 % scatter) of three noise models come
    back as filters within 0.03 decades (7 %) of the model at every frequency of the
    band (measured 0.004, 0.024 and 0.001), with the corners they have: the geophone's
    two zeros and two poles. A resonance (the microseism's, Q = 2) is beyond real
    corners: that fit stays 0.09 decades rms from its lines, and says so."""
    from idworkbench.data.noise_model import fit_asd
    rng = np.random.default_rng(0)
    f = np.linspace(1e-3, 30, 3000)
    scatter = lambda: np.exp(0.05 * rng.standard_normal(f.size))
    for true in (GEO, T240_HF, Filter(3e-7, (), (1.0, 1.0))):
        fit = fit_asd(f, np.abs(true.response(f)) * scatter())
        band = np.logspace(-3, np.log10(30), 50)
        assert np.max(np.abs(np.log10(np.abs(fit.filter.response(band) / true.response(band))))) < 0.03, fit
    assert len(fit_asd(f, np.abs(GEO.response(f))).filter.zeros_hz) == 2
    assert fit_asd(f, np.abs(GROUND.response(f)) * scatter()).rms_error > 0.05
    with pytest.raises(ModelError, match="1 of 3 points are not positive"):
        fit_asd([1.0, 2.0, 3.0], [1.0, -1.0, 1.0])


@pytest.mark.parametrize("band", [pytest.param((0.01, 100), marks=pytest.mark.slow),
                                  pytest.param((0.1, 10), marks=pytest.mark.slow), (1e-3, 1e3)])
def test_a_noise_with_a_flat_floor_and_an_f2_rise_is_fitted_closer_than_a_hand_drawn_filter(band):
    """1e-8 sqrt(1 + f^-4) (a floor, rising as f^-2 below 1 Hz): from the spread start
    alone the fit had ended 150-380 % rms off (its poles at the band's ends). Now each
    is within 6 % rms and 18 % worst (measured 5.0 / 5.6 / 4.7 % rms); the baseline, the
    filter anyone would draw, a double pole at the band's bottom / 100 and two zeros at
    1 Hz, is 41 % off at 1 Hz."""
    from idworkbench.data.noise_model import fit_asd
    f = np.geomspace(*band, 500)
    asd = 1e-8 * np.sqrt(1 + f ** -4.0)
    fit = np.abs(fit_asd(f, asd).filter.response(f)) / asd - 1
    p = band[0] / 100
    hand = np.abs(Filter(1e-8 * p ** 2, (1.0, 1.0), (p, p)).response(f)) / asd - 1
    assert np.sqrt(np.mean(fit ** 2)) < 0.06 and np.max(np.abs(fit)) < 0.18
    assert np.max(np.abs(fit)) < np.max(np.abs(hand))


def test_a_measured_noise_in_a_spec_is_fitted_and_blended(tmp_path, capsys):
    """`noise = { file = ... }`: the geophone's noise as two text columns, fitted, gives
    the blend of the model it was drawn from to 1 %; the fit is in the JSON and the text."""
    rng = np.random.default_rng(1)
    f = np.linspace(1e-3, 30, 3000)
    noisy = np.abs(GEO.response(f)) * np.exp(0.05 * rng.standard_normal(f.size))
    np.savetxt(tmp_path / "geo.txt", np.column_stack([f, noisy]))
    spec = tmp_path / "blend.toml"
    spec.write_text('[sensors.pos]\nnoise = { gain = 1e-10 }\n[sensors.geo]\nnoise = { file = "geo.txt" }\n')
    assert main(["blend", str(spec), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["noise_fits"]["geo"]["rms_error_decades"] < 0.02
    assert out["achieved"] == pytest.approx(optimal_blend({"pos": POS, "geo": GEO}).achieved, rel=0.01)
    assert main(["blend", str(spec)]) == 0
    assert "geo: noise fit:" in capsys.readouterr().out
    spec.write_text(spec.read_text().replace('file = "geo.txt"', 'file = "geo.txt", order = 3'))
    assert main(["blend", str(spec)]) == 2
    assert "sensors.geo.noise" in capsys.readouterr().err


def test_a_sensor_correction_from_the_measured_floor(test_data, tmp_path, capsys):
    """The end station's floor seismometer (DTT, 19 lines 1-19 Hz, nm/s) as the ground
    of a sensor correction, H2 in its band: designed below the ground alone and the
    seismometer alone, and the fit's 0.17 decades from the bumpy lines is said (real
    corners do not follow its 8 and 19 Hz peaks)."""
    floor = test_data / "dtt" / "test_DTT_20_f_pts.xml"
    spec = tmp_path / "correction.toml"
    spec.write_text(f'objective = "h2"\nband = [1, 19]\n[sensors.ground]\n'
                    f'noise = {{ file = "{floor}", scale = 1e-9, integrate = 1 }}\n'
                    '[sensors.seismometer]\nnoise = { gain = 1e-6, zeros_hz = [0.03, 0.03], poles_hz = [0.001, 0.001] }\n')
    assert main(["blend", str(spec), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert 0.1 < out["noise_fits"]["ground"]["rms_error_decades"] < 0.2
    from idworkbench.system.blends import GRID_HZ, _asd, _band_pass, _h2_on_grid
    fit = out["noise_fits"]["ground"]
    ground = Filter(fit["gain"], tuple(fit["zeros_hz"]), tuple(fit["poles_hz"]))
    band = _band_pass((1.0, 19.0))
    none, full = (_h2_on_grid(_asd(band * n.statespace(), GRID_HZ) ** 2, GRID_HZ) for n in (ground, SEISMOMETER))
    assert out["achieved"] < min(none, full)


def test_a_weighted_h2_blend_is_designed_with_its_states():
    """The weight on the blended noise realized balanced, as the noises are: unbalanced,
    the weighted H2 blend of the three band-limited sensors had come out with no states
    (152 against a limit of 5.5). Measured now: 9.00 (19 states), below the geophone
    and seismometer blended first (10.05), the best nesting."""
    noises = {"pos": POS, "geo": GEO_HF, "t240": T240_HF}
    blend = optimal_blend(noises, objective="h2", band_hz=(0.01, 10.0), weight=FLAT)
    assert blend.limit < blend.achieved < 2.5 * blend.limit and blend.achieved < blend.best_baseline[1]


# --- against baselines (issue 42): a design never loses to a filter drawn by hand ---------
def _plain(noises: dict) -> list:
    return [n.statespace() if isinstance(n, Filter) else n for n in noises.values()]


def _pair_peak_rms(noises: list, order: int, crossover: np.ndarray, rms_band: tuple, low_first: bool):
    """Peak and rms (over ``rms_band``) of the classical pair of ``order`` at each of
    ``crossover`` (Hz), the low-pass on the first noise if ``low_first``; computed here
    from the pair's own polynomials, not from the design's code."""
    from idworkbench.model.filters import complementary_pair
    from idworkbench.system.blends import _asd
    f = np.r_[0.0, np.logspace(-6, 5, 4001)]
    s = 2j * np.pi * f
    power = [_asd(n, f) ** 2 for n in noises]
    inside = (f >= rms_band[0]) & (f <= rms_band[1])
    peaks, rmss = [], []
    for fc in crossover:
        low, high = (np.abs(np.polyval(tf.num[0][0], s) / np.polyval(tf.den[0][0], s)) ** 2
                     for tf in (control.tf(h) for h in complementary_pair(fc, order)))
        first, second = (low, high) if low_first else (high, low)
        blended = first * power[0] + second * power[1]
        peaks.append(np.sqrt(blended.max()))
        rmss.append(np.sqrt(np.trapezoid(blended[inside], f[inside])))
    return np.array(peaks), np.array(rmss)


def _random_noise(rng) -> Filter:
    """A proper ASD model: a gain of 1e-11-1e-8, up to two zeros below 1 Hz and as many
    poles, or one more, anywhere in 1 mHz-10 Hz."""
    zeros = tuple(sorted(10 ** rng.uniform(-3, 0, rng.integers(0, 3))))
    poles = tuple(sorted(10 ** rng.uniform(-3, 1, len(zeros) + rng.integers(0, 2))))
    return Filter(10 ** rng.uniform(-11, -8), zeros, poles)


@pytest.mark.parametrize("seed", [0, pytest.param(1, marks=pytest.mark.slow), pytest.param(2, marks=pytest.mark.slow)])
def test_no_classical_pair_beats_a_design_on_random_noises(seed):
    """Random pairs of noise models (three draws of two pairs): no complementary pair of
    order 1-4 at any of 25 crossovers a decade, the low-pass on either sensor, has a
    lower peak than the 'hinf' design (to its 0.1 % tie and 0.2 % reduction), nor both
    a lower peak and a lower rms than the default 'mixed' design."""
    rng = np.random.default_rng(seed)
    for _ in range(2):
        noises = {"a": _random_noise(rng), "b": _random_noise(rng)}
        plain = _plain(noises)
        peak_design = optimal_blend(noises, objective="hinf")
        mixed = optimal_blend(noises)
        crossover = np.logspace(np.log10(mixed.rms_band_hz[0]), np.log10(mixed.rms_band_hz[1]), 60)
        for order in (1, 2, 3, 4):
            for low_first in (True, False):
                peaks, rmss = _pair_peak_rms(plain, order, crossover, mixed.rms_band_hz, low_first)
                assert peaks.min() >= peak_design.achieved / 1.004, (noises, order, low_first)
                assert not np.any((peaks < mixed.peak / 1.001) & (rmss < mixed.rms / 1.001)), (noises, order)
        # each within its reduction (0.2 %) of its own optimum
        assert mixed.peak <= 1.05 * 1.004 * peak_design.achieved and mixed.rms <= peak_design.rms * 1.003


def test_the_default_blend_keeps_its_peak_near_the_limit_and_beats_kontrol_at_kontrols_peak():
    """The default objective ('mixed') on the pairs kontrol designs: the peak within
    1.05 x the pointwise limit, and the least rms (over the band where the noises have
    their corners) for that peak. kontrol's H-infinity filters pass a higher peak
    (1.49 x the limit for the position sensor and geophone) for a lower rms: asked for
    kontrol's own peak (peak_factor), ours is at or below kontrol in both, to 0.2 %
    (geophone and seismometer: both at the limit, 3.702e-11 and 3.701e-11). Measured:
    position sensor and geophone, default rms 8.95e-11 at peak 1.049e-10; at kontrol's
    peak 6.15e-11 against kontrol's 6.19e-11 (with twice the basis poles, 8.71e-11 at
    1.05 x: within 1.05 x of the least peak no blend of these poles reaches kontrol's rms)."""
    kontrol = pytest.importorskip("kontrol")
    from idworkbench.system.blends import _norm, _rms
    for pair in (("pos", "geo"), ("geo", "t240")):
        models = {"pos": POS, "geo": GEO, "t240": T240}
        noises = {name: models[name] for name in pair}
        plain = _plain(noises)
        blend = optimal_blend(noises)
        n1, n2 = (control.tf(*n.polynomials()) for n in noises.values())
        theirs = [control.ss(h) for h in kontrol.complementary_filter.synthesis.hinfcomplementary(n1, n2)]
        their_rms, their_peak = _rms(theirs, plain, blend.rms_band_hz), _norm(theirs, plain, "hinf")
        limit = noise_limit(plain, "hinf")
        assert blend.objective == "mixed" and blend.peak <= 1.05 * limit
        at_theirs = optimal_blend(noises, peak_factor=max(their_peak / limit / 1.001, 1.0))
        print(f"{pair}: default rms {blend.rms:.4g} peak {blend.peak:.4g}; at kontrol's peak rms {at_theirs.rms:.4g} "
              f"peak {at_theirs.peak:.4g}; kontrol rms {their_rms:.4g} peak {their_peak:.4g} (limit {limit:.4g})")
        assert at_theirs.peak <= their_peak * 1.002 and at_theirs.rms <= their_rms * 1.002


def test_the_unweighted_three_sensor_blend_beats_a_low_pass_on_the_position_sensor():
    """Three sensors, each best in a band of its own, unweighted: a first-order
    low-pass on the position sensor and the rest to the geophone (the seismometer
    unused), its crossover the best of 121, is beaten in peak by the 'hinf' design and
    in rms, at no higher peak, by the default."""
    noises = {"pos": POS, "geo": GEO_HF, "t240": T240_HF}
    plain = _plain(noises)
    peak_design, mixed = optimal_blend(noises, objective="hinf"), optimal_blend(noises)
    crossover = np.logspace(-4, 2, 121)
    peaks, rmss = _pair_peak_rms(plain[:2], 1, crossover, mixed.rms_band_hz, True)
    print(f"hand-drawn: peak {peaks.min():.4g}; hinf {peak_design.achieved:.4g}; mixed rms {mixed.rms:.4g}")
    assert peak_design.achieved < peaks.min()
    assert not np.any((peaks <= mixed.peak) & (rmss < mixed.rms))


@pytest.mark.parametrize("noises, band", [
    ({"pos": POS, "geo": GEO}, (0.05, 5.0)),
    ({"geo": GEO, "t240": T240}, (0.05, 5.0)),
    ({"pos": POS, "geo": GEO, "t240": T240}, (0.01, 10.0)),
])
def test_band_h2_blends_never_pass_the_noisiest_sensor(noises, band):
    """H2 in a band: free outside it, the filters had reached |H| of 6-11 there, and
    the blended noise 7-11 x the noisier sensor's at DC. Now the blended noise is at or
    below the noisiest sensor's at every frequency from 1e-4 to 1e4 Hz."""
    from idworkbench.system.blends import _asd, _blended_power
    blend = optimal_blend(noises, objective="h2", band_hz=band)
    f = np.logspace(-4, 4, 4001)
    plain = _plain(noises)
    noisiest = np.max([_asd(n, f) for n in plain], axis=0)
    assert np.all(np.sqrt(_blended_power(blend.filters, plain, f)) <= noisiest * (1 + 1e-6))


def test_strictly_proper_noises_stay_at_their_limits():
    """Noises that fall at high frequency (where kontrol's H-infinity design had not
    returned in 90 s and its H2 design failed in SLICOT): the peak design within
    1.2 x the pointwise limit."""
    noises = {"pos": Filter(1e-10, (), (100.0,)), "geo": Filter(1e-8, (1.0, 1.0), (0.01, 0.01, 50.0))}
    blend = optimal_blend(noises, objective="hinf")
    assert blend.achieved <= 1.2 * blend.limit and blend.complementarity_error(F) < 1e-9


def test_a_design_that_loses_to_a_baseline_returns_the_baseline_and_says_so(monkeypatch):
    """The guarantee, tested where it acts: with the convex design spoiled (the
    geophone alone, a hundred times the position sensor at DC), the best baseline is returned, named as the method, and the
    result says the design lost; every baseline's objective is in the result."""
    import idworkbench.system.blends as blends
    real = blends.solve

    def spoiled(basis, magnitude, **kw):
        x, least = real(basis, magnitude, **kw)
        bad = np.zeros_like(x)
        bad[1, 0] = 1.0
        return bad, least

    monkeypatch.setattr(blends, "solve", spoiled)
    blend = optimal_blend({"pos": POS, "geo": GEO}, objective="hinf")
    assert not blend.method.startswith("convex") and blend.baselines[blend.method] == blend.achieved
    assert any("lost to this baseline" in n for n in blend.notes)
    assert blend.achieved <= min(blend.baselines.values()) * (1 + 1e-9)
    summary = blend.to_dict()
    assert {"peak", "rms", "limit", "baselines", "method"} <= set(summary) and "best other baseline" in str(blend)
