"""Sensors, actuators, banks, blends and loops, checked against physics and python-control."""

import control
import numpy as np
import pytest

import idworkbench as iw
from idworkbench import builtin
from idworkbench.model.filters import Filter
from idworkbench.system.signals import build

F = np.array([0.05, 0.3, 1.0, 3.0, 12.0, 40.0, 150.0])


@pytest.fixture(scope="module")
def stanford():
    return build(iw.load_model("stanford_platform"))


@pytest.fixture(scope="module")
def quad():
    return build(iw.load_model("quad2005_damped"))


@pytest.fixture(scope="module")
def double():
    return build(iw.load_model("double_stage"))


def test_front_vertical_voice_coil_to_front_vertical_geophone(stanford):
    """Co-located velocity sensing: the geophone is the voice coil point's velocity
    along its axis, times the geophone's response, times the coil driver."""
    h = stanford.response("vc_v1", "geo_v1", F, closed=False)
    # the same point's displacement along z: the platform's z, pitch and roll at that point
    x, y = 0.45, 0.0
    motion = stanford.response("vc_v1", ["platform_z", "platform_roll", "platform_pitch"], F, closed=False)
    point = motion[:, 0, 0] + y * motion[:, 1, 0] - x * motion[:, 2, 0]
    s = 2j * np.pi * F
    w0 = 2 * np.pi * 1.0
    geophone = 276.0 * s * s ** 2 / (s ** 2 + 2 * 0.7 * w0 * s + w0 ** 2)
    np.testing.assert_allclose(h, geophone * point, rtol=1e-8)
    # co-located and passive: the velocity / force phase stays within +-90 deg above the
    # geophone and coil-driver corners
    band = (F > 3) & (F < 100)
    phase = np.degrees(np.angle(h[band] / (geophone[band] / s[band]) /
                                Filter(gain=20.0, poles_hz=(500.0,)).response(F[band])))
    assert np.all(np.abs(phase) <= 90.0 + 1e-6)


def test_transfer_is_python_control_frequency_response_data_with_names(stanford):
    frd = stanford.transfer("vc_v1", ["geo_v1", "platform_z"], F, closed=False)
    assert isinstance(frd, control.FrequencyResponseData)
    assert list(frd.input_labels) == ["vc_v1"] and list(frd.output_labels) == ["geo_v1", "platform_z"]
    np.testing.assert_allclose(frd.omega, 2 * np.pi * F)
    h = stanford.response("vc_v1", ["geo_v1", "platform_z"], F, closed=False)
    np.testing.assert_array_equal(frd.frdata, np.moveaxis(h, 0, -1))


def test_actuator_reaction_is_felt_by_the_ground(stanford):
    # A voice coil between platform and ground is an internal force: statically the
    # springs unload by what the coil pushes, so the ground feels nothing net; far above
    # the suspension modes the platform stands still and the ground takes the reaction.
    h = stanford.response("vc_v1", "ground_z_force", np.array([1e-3, 5e3]), closed=False)
    coil = Filter(gain=20.0, poles_hz=(500.0,)).response(np.array([1e-3, 5e3]))
    assert abs(h[0]) < 1e-5 * 20.0
    assert h[1] == pytest.approx(-coil[1], rel=1e-2)


def test_local_damping_loops_damp_every_suspension_mode(stanford):
    def suspension(modes):   # the six platform modes below 50 Hz (coil and filter modes are far above)
        return [z for f, z, d in zip(modes.frequency_hz, modes.damping_ratio, modes.dominant)
                if d.startswith("platform.") and f < 50]
    open_, closed = suspension(stanford.modes(closed=False)), suspension(stanford.modes())
    assert len(open_) == len(closed) == 6
    assert max(open_) < 0.01 and min(closed) > 0.15
    assert all(stanford.modes().stable)


@pytest.mark.filterwarnings("ignore:Unused")   # the plant has signals this test leaves alone
def test_closed_loop_equals_python_control_interconnect(stanford):
    """Our linear-fractional closure against python-control's own interconnection of
    the same plant and loop filters, by signal name."""
    plant = stanford.open_loop
    blocks, connections = [plant], []
    for name, loop in stanford.loops.items():
        k = (Filter(gain=loop.gain).times(loop.filter)).statespace()
        blocks.append(control.ss(k.A, k.B, k.C, k.D, inputs=[f"{name}_in"], outputs=[name], name=name))
    for name, loop in stanford.loops.items():
        connections.append([f"{name}.{name}_in", f"{plant.name}.{loop.input}"])
    inputs = [f"{plant.name}.{i}" for i in ["ground_z", "vc_v2"]]
    outputs = [f"{plant.name}.{o}" for o in ["geo_v1", "platform_pitch"]]
    # each drive input of the plant receives its loop output plus the external drive
    for name, loop in stanford.loops.items():
        connections.append([f"{plant.name}.{loop.output}", f"{name}.{name}"])
    theirs = control.interconnect(blocks, connections=connections, inplist=inputs, outlist=outputs)
    ours = stanford.closed_loop()
    oi = [list(ours.input_labels).index(x) for x in ["ground_z", "vc_v2"]]
    oo = [list(ours.output_labels).index(x) for x in ["geo_v1", "platform_pitch"]]
    from idworkbench.system.freqresp import frequency_response
    h_ours = frequency_response(ours.A, ours.B[:, oi], ours.C[oo], ours.D[np.ix_(oo, oi)], F)
    h_theirs = frequency_response(theirs.A, theirs.B, theirs.C, theirs.D, F)
    np.testing.assert_allclose(h_ours, h_theirs, rtol=1e-8, atol=1e-10 * np.abs(h_theirs).max())


def test_sensor_bank_resolves_the_six_dofs(quad):
    bank = quad.banks["m0_osem"]
    assert bank.dofs == ["L", "T", "V", "R", "P", "Y"]
    # a force on a top-mass DOF: the bank's DOF output is that DOF's motion (the
    # structure is fixed), at every frequency
    pairs = [("x", "L"), ("y", "T"), ("z", "V"), ("roll", "R"), ("pitch", "P"), ("yaw", "Y")]
    for dof, label in pairs:
        h = quad.response(f"top_{dof}_force", [f"m0_osem_{label}", f"top_{dof}"], F, closed=False)
        np.testing.assert_allclose(h[:, 0, 0], h[:, 1, 0], rtol=1e-9)


def test_drive_bank_applies_pure_dof_forces(quad):
    outs = ["top_x", "top_pitch", "uim_yaw", "tst_z", "tst_pitch"]
    for dof, label in [("x", "L"), ("pitch", "P"), ("yaw", "Y"), ("z", "V")]:
        via_bank = quad.response(f"m0_drive_{label}", outs, F, closed=False)
        direct = quad.response(f"top_{dof}_force", outs, F, closed=False)
        np.testing.assert_allclose(via_bank, direct, rtol=1e-9, atol=1e-12 * np.abs(direct).max())


def test_damping_on_and_off_for_the_test_mass(quad):
    """The top-mass damping loops damp the modes of the whole chain; with them open
    the suspension is undamped (the model has no losses)."""
    closed, opened = quad.modes(), quad.modes(open=list(quad.loops))
    mech_closed = [(f, z) for f, z, d in zip(closed.frequency_hz, closed.damping_ratio, closed.dominant)
                   if d.split(".")[0] in ("top", "uim", "pum", "tst")]
    assert all(closed.stable)
    assert max(z for z, d in zip(opened.damping_ratio, opened.dominant) if "." in d) < 1e-9
    # the test mass longitudinal mode (0.44 Hz): damped from the top mass, weakly
    f = np.linspace(0.40, 0.48, 400)
    peak_open = np.max(np.abs(quad.response("structure_x", "tst_x", f, open=list(quad.loops))))
    peak_closed = np.max(np.abs(quad.response("structure_x", "tst_x", f)))
    assert peak_closed < peak_open / 10
    assert sum(1 for _, z in mech_closed if z > 0.02) >= 16


def test_double_stage_isolation_factor_at_10_hz(double):
    f = np.array([1.0, 3.0, 10.0, 30.0])
    for dof in ("x", "z"):
        opened = np.abs(double.response(f"ground_{dof}", f"stage2_{dof}", f, closed=False))
        closed = np.abs(double.response(f"ground_{dof}", f"stage2_{dof}", f))
        print(dof, "open", opened, "closed", closed)
        assert closed[2] < 1e-3, "isolation factor 1000 at 10 Hz"
        assert opened[2] > 0.1                  # the stiff suspension alone barely isolates
    assert all(double.modes().stable)


def test_double_stage_loops_have_a_70_hz_bandwidth(double):
    f = np.logspace(0, 3, 1200)
    for name in ("loop1_v1", "loop1_h2", "loop2_v3", "loop2_h1"):
        loop = double.loops[name]
        # the loop gain: break this loop, drive its actuator, read its blend
        plant = double.response(loop.output, loop.input, f, open=[name])
        gain = -plant * loop.gain * loop.filter.response(f)
        crossing = f[np.argmin(np.abs(np.abs(gain) - 1))]
        margin = 180 + np.degrees(np.angle(gain[np.argmin(np.abs(np.abs(gain) - 1))]))
        assert 55 < crossing < 90, (name, crossing)
        assert margin > 30, (name, margin)


def test_bad_signal_layer_input_is_located():
    base = iw.load_model("stanford_platform")
    text = iw.write_model(base).replace('input = "geo_v1"', 'input = "geo_v9"')
    model = iw.read_model(text, "st.toml")
    with pytest.raises(iw.ModelError, match=r"st\.toml:\d+ at 'controls\.damp_v1\.input'.*geo_v9"):
        build(model)
    import dataclasses
    sensors = dict(base.sensors)
    sensors["geo_v1"] = dataclasses.replace(sensors["geo_v1"], stage="ground")
    with pytest.raises(iw.ModelError, match="fixed body"):
        build(dataclasses.replace(base, sensors=sensors))
    sensors["geo_v1"] = dataclasses.replace(base.sensors["geo_v1"], reference="ground")
    with pytest.raises(iw.ModelError, match="takes no reference"):
        build(dataclasses.replace(base, sensors=sensors))


def test_builtin_signal_models_round_trip(tmp_path):
    for name in ("stanford_platform", "double_stage", "quad2005_damped"):
        model = iw.load_model(name)
        assert iw.read_model(iw.write_model(model)) == model


def test_extends_reports_errors_in_the_extending_file(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('[model]\nextends = "quad2005"\n\n[sensors.s1]\nkind = "position"\nstage = "topp"\n'
                    'direction = [1, 0, 0]\nreference = "structure"\n')
    with pytest.raises(iw.ModelError) as err:
        iw.load_model(path)
    assert err.value.file == str(path) and err.value.line == 6 and "topp" in str(err.value)
    # a parameter changed here that breaks an inherited element: located in the base file
    path.write_text('[model]\nextends = "quad2005"\n\n[parameters]\nm_tst = -1.0\n')
    with pytest.raises(iw.ModelError) as err:
        iw.load_model(path)
    base = builtin.path("models", "quad2005")
    assert err.value.file == str(base) and err.value.key == "stages.tst.mass"
    assert base.read_text().splitlines()[err.value.line - 1].strip() == 'mass = "m_tst"'



def test_state_space_control_law_equals_its_zpk_twin():
    """A loop filter given as state-space matrices behaves exactly like the same filter
    given as zeros and poles, and survives a trip through the model file."""
    from idworkbench.model.filters import StateSpaceFilter
    base = iw.load_model("stanford_platform")
    ss = Filter(poles_hz=(300.0,)).statespace()
    as_ss = StateSpaceFilter(*(tuple(map(tuple, m)) for m in (ss.A, ss.B, ss.C, ss.D)))
    model = base.with_values({f"controls.damp_{k}.filter": as_ss for k in ("v1", "h1", "v2", "h2", "v3", "h3")}, recut=True)
    again = iw.read_model(iw.write_model(model))
    assert again == model and isinstance(again.controls["damp_v1"].filter, StateSpaceFilter)
    np.testing.assert_allclose(build(again).response("vc_v1", "geo_v1", F),
                               build(base).response("vc_v1", "geo_v1", F), rtol=1e-10)


def test_malformed_state_space_filter_is_located():
    text = (iw.write_model(iw.load_model("platform"))
            + '\n[sensors.s]\nkind = "position"\nstage = "platform"\ndirection = [0, 0, 1]\n'
              'reference = "ground"\n\n[actuators.a]\nkind = "force"\nstage = "platform"\n'
              'direction = [0, 0, 1]\nreference = "ground"\n\n[controls.k]\nkind = "loop"\n'
              'input = "s"\noutput = "a"\nfilter = { a = [[-1.0]], b = [[1.0, 2.0]], c = [[1.0]], d = [[0.0]] }\n')
    with pytest.raises(iw.ModelError, match=r"k\.toml:\d+ at 'controls\.k\.filter\.b': b is not a 1x1 array"):
        iw.read_model(text, "k.toml")
    fixed = iw.read_model(text.replace("b = [[1.0, 2.0]]", "b = [[1.0]]"))
    assert build(fixed).closed_loop().nstates == build(fixed).open_loop.nstates + 1


def test_sensor_noise_model(stanford):
    noise = stanford.sensors["geo_v1"].noise
    f = np.array([0.01, 1.0, 100.0])
    np.testing.assert_allclose(noise(f), 5e-9 * np.sqrt(1 + (1.0 / f) ** 2), rtol=1e-12)
    assert "geo_v1_noise" in stanford.input_names() and "vc_v1_noise" in stanford.input_names()
    # sensor noise adds to the sensor output one for one
    h = stanford.response("geo_v1_noise", "geo_v1", np.array([1e4]), closed=False)
    assert h[0] == pytest.approx(1.0)
