"""Optimal complementary filters (issue 32): against KAGRA's kontrol on two sensors,
against the pointwise limit and nested pairs on three, complementary to rounding, and
from the command line."""

from __future__ import annotations

import itertools
import json

import control
import numpy as np
import pytest

from idworkbench.app.cli import main
from idworkbench.system.blends import _norm, noise_limit, optimal_blend
from idworkbench.errors import ModelError
from idworkbench.model.filters import Filter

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
    hinfsyn): ours is at least as good in its own objective, to 0.1 %, and no better
    than the pointwise limit no blend beats. (With a frequency weight on both noises,
    kontrol's call did not return in 600 s; ours took 0.15 s.)"""
    models = {"pos": POS, "geo": GEO, "t240": T240}
    noises = {name: models[name] for name in pair}
    blend = optimal_blend(noises, objective="hinf")
    theirs = kontrol_hinf(*noises.values())
    print(f"{pair}: ours {blend.achieved:.5g}, kontrol {theirs:.5g}, limit {blend.limit:.5g}")
    assert blend.achieved <= 1.001 * theirs
    assert blend.limit * (1 - 1e-6) <= blend.achieved <= blend.bound * (1 + 1e-6)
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
    the three-sensor design reaches the pointwise limit to 0.1 % and is no worse than
    any pair blended twice (measured: 9.9518e-11 against a limit of 9.9499e-11; the
    best nested pair reaches 9.9518e-11 too, the worst 1.009e-10: on these noises the
    peak is where one pair decides, so three sensors gain nothing over the best nesting)."""
    noises = {name: n.statespace() for name, n in (("pos", POS), ("geo", GEO), ("t240", T240))}
    three = optimal_blend(noises, objective="hinf")
    pairs = {(a, b, c): nested((a, b), c, noises) for a, b, c in itertools.permutations(noises) if a < b}
    print(f"three {three.achieved:.5g}, nested {pairs}, limit {three.limit:.5g}")
    assert three.achieved <= 1.001 * three.limit and three.achieved <= 1.001 * min(pairs.values())
    assert three.complementarity_error(F) < 1e-9 and len(three.filters) == 3


def test_an_h2_blend_lies_between_its_limit_and_its_certificate():
    """H2 in a band (0.05-5 Hz): the blend's own H2 norm, from its filters (integrated
    over frequency), is above what no blend beats (the pointwise, non-causal limit) and
    below the synthesis's certificate, and agrees with the Lyapunov equation of its
    blended noise (well conditioned for two sensors)."""
    from synthesis.verify import h2_norm
    blend = optimal_blend({"pos": POS, "geo": GEO}, objective="h2", band_hz=(0.05, 5.0))
    assert blend.limit < blend.achieved <= blend.bound
    n = blend.blended_noise()
    assert h2_norm(n.A, n.B, n.C, n.D) == pytest.approx(blend.achieved, rel=1e-3)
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
    assert three.limit < three.achieved <= three.bound and three.achieved < 1.15 * three.limit
    f = np.logspace(-8, 6, 200001)
    assert np.sqrt(2 * np.trapezoid(three.blended_asd(f) ** 2, f)) == pytest.approx(three.achieved, rel=1e-5)


@pytest.mark.parametrize("call, said", [
    (lambda: optimal_blend({"pos": POS}), "1 sensor(s): a blend needs two or more"),
    (lambda: optimal_blend({"pos": POS, "geo": GEO}, objective="h2"), "an h2 blend needs its band"),
    (lambda: optimal_blend({"pos": POS, "geo": GEO}, objective="hinf", band_hz=(1, 2)), "with objective = 'h2'"),
    (lambda: optimal_blend({"pos": POS, "geo": Filter(1.0, (1.0,))}), "more zeros than poles"),
    (lambda: optimal_blend({"pos": POS, "geo": Filter(1.0, (), (0.0,))}), "poles with Re >= 0"),
])
def test_blends_that_cannot_be(call, said):
    with pytest.raises(ModelError, match=said.replace("(", "\\(").replace(")", "\\)")):
        call()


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


def test_a_blend_exported_to_foton_reads_back_as_designed(tmp_path, capfd):
    """LIGO's Foton library (python-foton) loads the exported blend without a message:
    one module per sensor, each design within 1 % and 1 deg of the continuous filter
    from 1 mHz to fs / 10 wherever the filter passes more than 1e-6, and the discrete
    filters still sum to one to 1e-4 (1.4e-5 measured; the bilinear transform's warping is all that
    separates them); the file is never overwritten."""
    foton = pytest.importorskip("foton")
    blend = optimal_blend({"pos": POS, "geo": GEO}, objective="hinf")
    path = tmp_path / "blend.txt"
    written = blend.export("foton", path, prefix="ISI")
    assert written["elements"] == 2
    capfd.readouterr()
    file = foton.FilterFile(str(path))
    assert file.valid()
    printed = capfd.readouterr()
    assert printed.out == "" and printed.err == "", printed
    band = np.logspace(-3, np.log10(16384 / 10), 400)
    designed = blend.response(band)
    total = 0
    for name, h in zip(blend.sensors, designed):
        fotons = foton.FilterDesign(file[f"ISI_BLEND_{name.upper()}"][0].design, 16384).freqresp(band)
        passed = np.abs(h) > 1e-6
        assert np.abs(np.abs(fotons / h) - 1)[passed].max() < 0.01
        assert np.abs(np.degrees(np.angle(fotons / h)))[passed].max() < 1.0
        total = total + fotons
    print(f"discrete blend: |sum - 1| up to {np.abs(total - 1).max():.2g}")
    assert np.abs(total - 1).max() < 1e-4
    with pytest.raises(FileExistsError):
        blend.export("foton", path)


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


# sensor correction: a microseism-like ground (m / sqrt(Hz): 3e-7 at DC, a Q = 2 peak at
# 0.15 Hz, falling as f^-4 above it), a T240-like seismometer in displacement (its noise
# rising as f^-2 below 30 mHz), and ground tilt read as g theta / w^2
GROUND = Filter(3e-7, (), (1.0, 1.0), (), ((0.15, 2.0),))
SEISMOMETER = Filter(1e-6, (0.03, 0.03), (0.001, 0.001))
TILT = Filter(1e-10)


def test_sensor_correction_beats_none_and_full_and_rolls_off_for_tilt():
    """The corrected position sensor's ground residual (1 - H) ground + H (seismometer
    + tilt), H2 over 0.01-10 Hz: below the ground itself (no correction, 10 x lower) and the
    seismometer with its tilt (H = 1), within 2 x of what no filter beats; H never amplifies
    the seismometer by more than 1.3 in the band; the tilt makes H roll off lower in
    frequency (0.54 at 3 mHz against 0.96 without, measured)."""
    from idworkbench.system.blends import _h2_on_grid, GRID_HZ, sensor_correction, tilt_noise, with_tilt, _asd
    plain = sensor_correction(GROUND, SEISMOMETER)
    tilted = sensor_correction(GROUND, SEISMOMETER, tilt=TILT)
    band = tilted.noises        # ground and seismometer, band-passed as the objective weighs them
    for blend in (plain, tilted):
        assert blend.sensors == ("ground", "seismometer") and blend.objective == "h2"
        assert blend.complementarity_error() < 1e-9
        assert blend.limit < blend.achieved < 2 * blend.limit       # measured 1.65 and 1.39 times
    # the synthesis's own H2 certifies the plain design, but its Lyapunov equation gives
    # 0 with the tilt's near-DC poles: that is said, and no bound is claimed
    assert plain.achieved <= plain.bound < 1.01 * plain.achieved
    assert tilted.bound == np.inf and any("no certificate" in n for n in tilted.notes)
    assert tilted.to_dict()["bound"] is None
    none, full = (_h2_on_grid(_asd(n, GRID_HZ) ** 2, GRID_HZ) for n in band)
    assert tilted.achieved < 0.9 * full and tilted.achieved < 0.2 * none   # measured 2.77e-8, 3.37e-8, 2.82e-7
    inside = np.logspace(-2, 1, 301)
    assert np.abs(tilted.response(inside)[1]).max() < 1.3
    h_plain, h_tilted = (np.abs(b.response([0.003])[1, 0]) for b in (plain, tilted))
    assert h_tilted < 0.7 * h_plain
    # the tilt's reading: g theta / w^2 at 0.1 Hz
    assert _asd(tilt_noise(TILT), [0.1])[0] == pytest.approx(9.81e-10 / (2 * np.pi * 0.1) ** 2, rel=1e-3)


def test_an_h_infinity_sensor_correction_amplifies_where_the_ground_is_small():
    """The known failure of the peak objective, kept as a test: the H-infinity H is
    fixed only at the corrected noise's peak, and passes the seismometer 10 times or
    more around 1-3 Hz (measured 18.9 at 1 Hz), where the ground is already small."""
    from idworkbench.system.blends import sensor_correction
    peak = sensor_correction(GROUND, SEISMOMETER, tilt=TILT, objective="hinf")
    assert peak.limit <= peak.achieved <= 1.5 * peak.limit
    assert np.abs(peak.response([1.0, 3.0])[1]).min() > 10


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
