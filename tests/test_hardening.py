"""Bad input of every kind the independent check tried: a located error and exit 2,
never a traceback, a hang or a silent wrong result."""

from __future__ import annotations

import re

import numpy as np
import pytest

import idworkbench as iw
from idworkbench.app.cli import main


@pytest.fixture
def files(tmp_path):
    (tmp_path / "ok.toml").write_text('[model]\nextends = "stanford_platform"\n')
    data = tmp_path / "data.h5"
    assert main(["measure", "stanford_platform", "--out", str(data), "--inputs", "vc_v1", "--outputs", "geo_v1",
                 "--band", "2:20", "--averages", "4"]) == 0
    return tmp_path, data


def run(capsys, *argv):
    code = main(list(argv))
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return code, err


@pytest.mark.parametrize("args, said", [
    (["measure", "stanford_platform", "--out", "{t}/x.h5", "--band", "0:10"], "0 < LOW < HIGH"),
    (["measure", "stanford_platform", "--out", "{t}/x.h5", "--averages", "0"], "must be at least 1"),
    (["measure", "stanford_platform", "--out", "{t}/x.h5", "--resolution", "0"], "must be above 0"),
    (["measure", "stanford_platform", "--out", "/nonexistent/x.h5"], "/nonexistent/x.h5: cannot write here"),
    (["measure", "stanford_platform", "--out", "{t}/x.h5", "--inputs", "nope"], "no input named 'nope'"),
    (["tf", "stanford_platform", "--input", "vc_v1", "--output", "geo_v1", "--freqs", "nan"], "finite and positive"),
    (["tf", "stanford_platform", "--input", "vc_v1", "--output", "geo_v1", "--plot", "{t}/no/b.png"], "cannot write here"),
    (["compare", "stanford_platform", "{d}", "--plots", "{t}/no/such"], "cannot be made"),
    (["compare", "stanford_platform", "{d}", "--map", "geo_v1=nosuch"],
     "no model output for the data channel named 'nosuch'"),
    (["identify", "{d}", "--order", "100000"], "more than the data's"),
    (["identify", "{d}", "--order", "0"], "must be at least 1"),
    (["diagnose", "stanford_platform", "{d}", "--refit", "0"], "must be at least 1"),
    (["synthesize", "quad2005_control", "--time-limit", "-5"], "--time-limit: -5 must be above 0"),
    (["synthesize", "quad2005_control", "--time-limit", "nan"], "--time-limit: nan is not a finite number"),
    (["synthesize", "quad2005_control", "--order", "100000"], "over the limit of 100 for a fixed order"),
    (["fit", "stanford_platform", "{d}", "--until-noise", "--time-limit", "inf", "--out", "{t}/n.toml"],
     "--time-limit: inf is not a finite number"),
    (["synthesize", "quad2005_control", "--prefix", "a b;c"], "letters, digits and underscores only"),
    (["synthesize", "quad2005_control", "--export", "foton", "--fs", "0", "--out", "{t}/c.txt"], "0 must be above 0"),
    (["synthesize", "{t}/nan.npz"], "A[0, 0] is nan: a plant's matrices must be finite"),
    (["measure", "stanford_platform", "--seed", "-1", "--out", "{t}/s.h5"], "-1 must be at least 0"),
    (["measure", "stanford_platform", "--averages", "1000000000000", "--out", "{t}/s.h5"], "over the limit of 0.5 GiB"),
    (["measure", "stanford_platform", "--resolution", "1e-9", "--out", "{t}/s.h5"], "over the limit of 0.5 GiB"),
    (["identify", "{d}", "--inputs", "nope"], "no input in the data named 'nope'"),
    (["measure", "stanford_platform", "--inputs", "vc_v1", "vc_v1", "--out", "{t}/dup.h5"],
     "channel 'vc_v1' appears more than once in the inputs"),
    (["fit", "stanford_platform", "{d}", "--out", "{t}/x.png", "--plot", "{t}/x.png"], "name the same file"),
    (["fit", "stanford_platform", "{d}", "--out", "{t}/x.toml", "--plot", "{t}/./x.toml"], "name the same file"),
    (["identify", "{t}/none.txt", "--fs", "256", "--inputs", "1", "--outputs", "2"], "none.txt: no such time-series file"),
    (["model", "{t}"], "is a folder"),
    (["review", "ham_reference", "--blends-plot", "{t}/no/b.png"], "cannot write here"),
    (["review", "ham_reference", "--blends-plot", "{t}/b.xyz"], "figures cannot be written as .xyz"),
    (["blend", "{t}/blend.toml", "--export", "json", "--out", "{t}/no/f.json"], "cannot write here"),
    (["blend", "{t}/blend.toml", "--export", "json", "--out", "{t}/exists.json"], "exists; choose another name"),
    (["synthesize", "{t}/empty.npz"], "empty.npz: cannot read a plant"),
])
def test_bad_arguments_are_refused_before_any_work(files, capsys, args, said):
    tmp, data = files
    (tmp / "empty.npz").write_bytes(b"")
    (tmp / "exists.json").write_text("{}")
    (tmp / "blend.toml").write_text("")        # never read: the outputs are checked first
    np.savez(tmp / "nan.npz", A=[[np.nan]], B1=[[1.0]], B2=[[1.0]], C1=[[1.0]], C2=[[1.0]], D11=[[0.0]],
             D12=[[1.0]], D21=[[1.0]])
    argv = [a.replace("{t}", str(tmp)).replace("{d}", str(data)) for a in args]
    try:
        code, err = run(capsys, *argv)
    except SystemExit as exit_:          # argparse refuses a malformed value itself
        code, err = exit_.code, capsys.readouterr().err
    assert code == 2 and said in err, err


def test_identify_columns_are_checked(files, capsys):
    tmp, _ = files
    series = tmp / "series.txt"
    np.savetxt(series, np.random.default_rng(0).standard_normal((512, 3)))
    code, err = run(capsys, "identify", str(series), "--fs", "256", "--inputs", "1", "--outputs", "99")
    assert code == 2 and "series.txt at 'columns': no column 99: the file has 3 columns" in err


def test_figures_are_never_overwritten_without_force(files, capsys):
    tmp, data = files
    plot = tmp / "b.png"
    plot.write_bytes(b"mine")
    argv = ["tf", "stanford_platform", "--input", "vc_v1", "--output", "geo_v1", "--freqs", "1,10", "--plot", str(plot)]
    code, err = run(capsys, *argv)
    assert code == 2 and "--force" in err and plot.read_bytes() == b"mine"
    assert main(argv + ["--force"]) == 0 and plot.read_bytes() != b"mine"


def test_debug_shows_the_traceback(capsys):
    with pytest.raises(iw.WorkbenchError):
        main(["model", "no_such_model", "--debug"])


def test_synthesize_stops_on_a_plant_no_controller_can_stabilize(tmp_path, capsys):
    from synthesis.plant import GeneralizedPlant, save_plant
    one = np.ones((1, 1))
    plant = GeneralizedPlant(np.array([[1.0]]), one, 0 * one, one, 0 * one, 0 * one, one, one, 0 * one, name="bad")
    path = save_plant(plant, tmp_path / "bad.npz")
    code, err = run(capsys, "synthesize", str(path))
    assert code == 2 and "cannot be stabilized by output feedback" in err and "stabilizable (A, B2)" in err \
        and "detectable (C2, A)" in err
    np.savez(tmp_path / "nod21.npz", **{k: getattr(plant, k) for k in ("A", "B1", "B2", "C1", "C2", "D11", "D12")})
    code, err = run(capsys, "synthesize", str(tmp_path / "nod21.npz"))
    assert code == 2 and "missing key(s) D21" in err


@pytest.mark.parametrize("line, said", [
    ('[parameters]\nm_tst = "10**10**10"\n', "cannot be evaluated"),
    ('[parameters]\nm_tst = "9**9**9**9"\n', "cannot be evaluated"),
    ('[parameters]\nm_tst = "' + "-" * 100000 + '1"\n', "at most 1000 characters"),
    ('[parameters]\nm_tst = ' + "9" * 400 + "\n", "too large"),
    ('[parameters]\nr_wire3 = 1e300\n', "radius 1e+300 m is out of range"),
    ('[springs.w]\nkind = ["wire"]\n', "spring kind ['wire'] is not known"),
    ('[stages.tst]\nmass = "m_tst"\ninertia = [1, 1, 1]\nposition = [1e40, 0, 0]\n', "position 1e+40 m is out of range"),
    ('[parameters]\nm_tst = nan\n', "not finite"),
])
def test_model_values_that_cannot_be_are_located(tmp_path, line, said):
    path = tmp_path / "bad.toml"
    path.write_text('[model]\nextends = "quad2005"\n' + line)
    with pytest.raises(iw.ModelError, match=re.escape(said)) as err:
        iw.load_model(path)
    assert re.search(r"\.toml:\d+ at '", str(err.value))          # the file, the line and the key


_CHAIN = "".join(f'p{i} = "p{i + 1} + 0"\n' for i in range(3000)) + "p3000 = 1\n"
_STAGES = "".join(f"[stages.s{i}]\nmass = 1\ninertia = [1, 1, 1]\nposition = [0, 0, {i}]\nfixed = true\n"
                  for i in range(600))
_SENSOR = ('[sensors.extra]\nkind = "geophone"\nstage = "top"\nposition = [0, 0, 0]\ndirection = [0, 0, 1]\n'
           'gain = 1\nunit = "V"\nnatural_frequency = 1\ndamping_ratio = 0.7\n')


@pytest.mark.parametrize("text, said", [
    # nested beyond what Python's TOML reader can follow (it raised RecursionError) ...
    ("[parameters]\nx = " + "{a = " * 3000 + "1" + "}" * 3000 + "\n", "deeper than TOML's reader can follow"),
    ("[parameters]\nx = " + "[" * 100000 + "]" * 100000 + "\n", "deeper than TOML's reader can follow"),
    # ... and beyond the limits
    ("[parameters]\nx = " + "[" * 40 + "1" + "]" * 40 + "\n", "deeper than 32 levels (idworkbench.limits.NESTING)"),
    ("[parameters]\n" + _CHAIN, "at 'parameters.p0': parameters refer to parameters more than 200 deep"),
    (_STAGES, "at 'stages': the model has 605 stages, over the limit of 500"),
    (_SENSOR + "filter = { poles_hz = [" + ", ".join(["1.0"] * 2000) + "] }\n",
     "at 'sensors.extra.filter': the filter has 2000 poles, over the limit of 64"),
    (_SENSOR + "filter = { a = [" + ", ".join(["[0.0]"] * 300) + "], b = [[1.0]], c = [[1.0]], d = [[0.0]] }\n",
     "at 'sensors.extra.filter.a': the state-space filter has 300 states, over the limit of 200"),
])
def test_model_files_beyond_the_limits_are_refused(tmp_path, text, said):
    path = tmp_path / "big.toml"
    path.write_text('[model]\nextends = "quad2005"\n' + text)
    with pytest.raises(iw.ModelError, match=re.escape(said)):
        iw.load_model(path)


def test_extends_cycles_are_found_and_named(tmp_path):
    (tmp_path / "a.toml").write_text('[model]\nextends = "b.toml"\n')
    (tmp_path / "b.toml").write_text('[model]\nextends = "a.toml"\n')
    (tmp_path / "self.toml").write_text('[model]\nextends = "self.toml"\n')
    with pytest.raises(iw.ModelError, match=r"a.toml:2 at 'model.extends'.*cycle: a.toml -> b.toml -> a.toml"):
        iw.load_model(tmp_path / "a.toml")
    with pytest.raises(iw.ModelError, match="cycle: self.toml -> self.toml"):
        iw.load_model(tmp_path / "self.toml")


def test_a_chain_of_extends_beyond_the_limit_is_refused(tmp_path):
    """20 models each extending the next (the last a built-in): refused at the 17th,
    naming the file; a chain of 3 loads."""
    for k in range(20):
        (tmp_path / f"m{k}.toml").write_text(f'[model]\nextends = "{f"m{k + 1}.toml" if k < 19 else "platform"}"\n')
    with pytest.raises(iw.ModelError, match=r"m16.toml.*more than 16 models \(idworkbench.limits.EXTENDS\)"):
        iw.load_model(tmp_path / "m0.toml")
    assert iw.load_model(tmp_path / "m17.toml").stages


def test_a_blend_of_too_many_sensors_is_refused(tmp_path):
    from idworkbench.controls.blends import read_blend_spec
    path = tmp_path / "many.toml"
    path.write_text("".join(f"[sensors.s{k}]\nnoise = {{ gain = 1.0 }}\n" for k in range(17)))
    with pytest.raises(iw.ModelError, match=r"many.toml.*17 sensors, over the limit of 16"):
        read_blend_spec(path)


def test_general_spring_stiffness_and_gravity_are_checked(tmp_path):
    path = tmp_path / "g.toml"
    path.write_text('[model]\nextends = "platform"\ngravity = nan\n')
    with pytest.raises(iw.ModelError, match="at 'model.gravity'"):
        iw.load_model(path)
    text = iw.builtin.path("models", "platform").read_text()
    assert "stiffness" in text
    path.write_text(text.replace('stiffness = "', 'stiffness_was = "', 0) + '\n[springs.extra]\nkind = "general"\n'
                    'upper_stage = "ground"\nlower_stage = "platform"\nstiffness = [-1, 1, 1, 1, 1, 1]\n')
    with pytest.raises(iw.ModelError, match="springs.extra.stiffness': negative stiffness on the diagonal"):
        iw.load_model(path)


def test_equilibrium_that_cannot_be_resolved_is_refused():
    """A model whose forces round to more than a millionth of its weight has no
    resolvable equilibrium: refused, not 'found in 0 iterations'."""
    from idworkbench.physics.assembly import assemble
    from idworkbench.physics.equilibrium import solve_equilibrium
    model = iw.load_model("platform")
    stiff = model.with_values({"model.gravity": 1e-12}, recut=True)
    with pytest.raises(iw.EquilibriumError, match="cannot be resolved"):
        solve_equilibrium(assemble(stiff))


def test_bad_measurement_files_are_located(tmp_path, capsys):
    import h5py
    bad = tmp_path / "no_response.h5"
    with h5py.File(bad, "w") as h5:
        h5.attrs["format"] = "idworkbench.TransferData/1"
        h5["frequency_hz"] = [1.0, 2.0]
    with pytest.raises(iw.WorkbenchError, match="no_response.h5: lacks response, uncertainty"):
        iw.load_measurement(bad)
    (tmp_path / "empty.mat").write_bytes(b"")
    with pytest.raises(iw.WorkbenchError, match="empty.mat: cannot read it as a MATLAB file"):
        iw.load_measurement(tmp_path / "empty.mat")
    with pytest.raises(iw.WorkbenchError, match="is a folder"):
        iw.load_measurement(tmp_path)
    with pytest.raises(iw.WorkbenchError, match="frequency point 2 of 2 is inf Hz"):
        iw.TransferData(np.array([1.0, np.inf]), np.ones((2, 1, 1), complex), ["geo_v1"], ["vc_v1"],
                        np.full((2, 1, 1), 0.01))


def _edited(tmp_path, name, edit):
    """A good measurement file, saved and then edited in HDF5 terms by ``edit``."""
    import h5py
    f = np.geomspace(1, 10, 5)
    h = np.ones((5, 1, 1), complex)
    path = iw.TransferData(f, h, ["geo_v1"], ["vc_v1"], np.full(h.shape, 0.01)).save(tmp_path / f"{name}.h5")
    with h5py.File(path, "r+") as h5:
        edit(h5)
    return path


def _replaced(name, **dataset):
    def edit(h5):
        del h5[name]
        h5.create_dataset(name, **dataset)
    return edit


@pytest.mark.parametrize("name, edit, said", [
    ("metadata", lambda h5: h5.attrs.__setitem__("metadata", "{nope"), "'metadata': attribute 'metadata' is not JSON"),
    ("numbers", lambda h5: h5.attrs.__setitem__("outputs", "[1]"), "'outputs': .* a list holding more than names"),
    ("text", lambda h5: h5.attrs.__setitem__("inputs", '"vc_v1"'), "'inputs': attribute 'inputs' is JSON str"),
    ("averages", lambda h5: h5.attrs.__setitem__("averages", "ten"), "'averages': .* whole number of averages"),
    ("nan", lambda h5: h5.attrs.__setitem__("averages", float("nan")), "'averages': .* whole number of averages"),
    ("strings", _replaced("response", data=np.array([b"a"] * 5)), "'response': 'response' is of type"),
    ("scalar", _replaced("frequency_hz", data=3.0), "no frequencies \\(an array of shape \\(\\)\\)"),
    ("group", lambda h5: (h5.__delitem__("response"), h5.create_group("response")), "'response' is a group"),
    # a compressed dataset of a few KB that would expand to 11.9 GiB is refused before it is read
    ("expands", _replaced("response", shape=(20000, 200, 200), dtype=complex, compression="gzip",
                          chunks=(100, 100, 100)), "would need 11.9 GiB, over the limit"),
])
def test_measurement_files_that_are_not_what_they_say(tmp_path, name, edit, said):
    path = _edited(tmp_path, name, edit)
    assert path.stat().st_size < 1e6
    with pytest.raises(iw.WorkbenchError, match=said):
        iw.load_measurement(path)


def test_infinite_mass_is_located(tmp_path):
    path = tmp_path / "m.toml"
    path.write_text('[model]\nextends = "quad2005"\n[parameters]\nm_tst = inf\n')
    with pytest.raises(iw.ModelError, match=r"m.toml:4 at 'parameters.m_tst': inf is not finite"):
        iw.load_model(path)


def test_unreachable_unstable_states_are_named_by_their_eigenvalues():
    from synthesis.design import synthesize
    from synthesis.errors import SynthesisError
    from synthesis.plant import GeneralizedPlant
    z = np.zeros((1, 1))
    # an unstable state that nothing reaches or sees: its own part, nothing to design
    plant = GeneralizedPlant(np.array([[2.0]]), z, z, z, z, np.eye(1), z, z, z, name="lone")
    with pytest.raises(SynthesisError, match=r"(unstable modes not reachable from u: 2|eigenvalues 2)"):
        synthesize(plant)


def test_a_state_space_filter_on_a_transducer_is_its_response():
    """A filter given by its matrices ({a, b, c, d}, documented for every filter) on an
    actuator or a sensor: the system's response is the same as with the zpk filter of
    that response (a first-order low-pass at 10 rad/s), also through the model file.
    It had ended in AttributeError ('StateSpaceFilter' object has no attribute
    'zeros_hz')."""
    from idworkbench.model.filters import Filter, StateSpaceFilter
    from idworkbench.model.modelfile import read_model, write_model
    model = iw.load_model("stanford_platform")
    actuator, sensor = list(model.actuators)[0], list(model.sensors)[0]
    low_pass = {"matrices": StateSpaceFilter(((-10.0,),), ((10.0,),), ((1.0,),), ((0.0,),)),
                "roots": Filter(poles_hz=(10 / (2 * np.pi),))}
    f = np.geomspace(1, 50, 20)
    responses = {}
    for form, filt in low_pass.items():
        changed = model.with_values({f"actuators.{actuator}.filter": filt, f"sensors.{sensor}.filter": filt},
                                    recut=True)
        system = iw.build(read_model(write_model(changed)))
        responses[form] = system.response([actuator], [sensor], f)
    assert np.max(np.abs(responses["matrices"] - responses["roots"])) <= 1e-12 * np.max(np.abs(responses["roots"]))


@pytest.mark.parametrize("call, said", [
    (lambda: iw.load_model(None), "a model is named by a file path or a built-in name, not NoneType"),
    (lambda: iw.load_model(5), "not int 5"),
    (lambda: iw.load_measurement(None), "a measurement is named by a file path, not NoneType"),
    (lambda: iw.build(iw.load_model("platform")).response(["platform_x_force"], ["platform_x"], "abc"),
     "frequencies 'abc' are not numbers"),
    (lambda: iw.TransferData(["1", "2"], np.ones((2, 1, 1)), ["a"], ["b"], np.full((2, 1, 1), 0.01)),
     "frequency_hz holds text values"),
    (lambda: iw.TransferData([1.0, 2.0], np.array([[["x"]], [["y"]]]), ["a"], ["b"], np.full((2, 1, 1), 0.01)),
     "response holds text values"),
])
def test_api_calls_with_wrong_types_get_a_clear_error(call, said):
    with pytest.raises(iw.WorkbenchError, match=re.escape(said)):
        call()


@pytest.mark.parametrize("model, change, said", [
    ("quad2005", {"springs.wire1_py.loss_angle": -1e-3}, "loss angle -0.001 rad is negative"),
    ("quad2005", {"springs.blade1_py.damping": -1.0}, "negative damping"),
    ("double_stage", {"controls.blend1_v1.crossover_hz": -0.1}, "crossover -0.1 Hz is not positive"),
])
def test_values_that_feed_energy_or_make_no_sense_are_refused(model, change, said):
    """A negative loss angle had given negatively damped modes nothing marked unstable;
    a negative blend crossover was accepted."""
    with pytest.raises(iw.ModelError, match=re.escape(said)):
        iw.build(iw.load_model(model).with_values(change, recut=True))


def test_a_stage_its_springs_do_not_hold_is_refused():
    """The Stanford platform, as built, a thousand times heavier: it would hang 1.6 m
    below its design (a model had been accepted with a 24.5 km sag). Ten times
    heavier, it sags 15 mm and builds."""
    platform = iw.freeze_design(iw.load_model("stanford_platform"))
    mass = platform.get("stages.platform.mass")
    with pytest.raises(iw.EquilibriumError, match="stage 'platform' hangs 1.63 m from its design position"):
        iw.build(platform.with_values({"stages.platform.mass": 1000 * mass}))
    assert iw.build(platform.with_values({"stages.platform.mass": 10 * mass})).modes().frequency_hz[0] > 0


def test_devices_binary_files_and_file_contents(files, capsys):
    """A model that extends /dev/zero, a channel map that is /dev/zero and a budget
    whose ASD file is /dev/zero had read until memory ran out; a binary model file was
    a codec error; a budget's ASD file that is some other text file had its content
    quoted in the error. Each is now a located error, before a byte is read where it
    can be, and no error quotes what a file holds."""
    tmp, data = files
    (tmp / "zero.toml").write_text('[model]\nname = "z"\nextends = "/dev/zero"\n')
    (tmp / "binary.toml").write_bytes(bytes(range(128, 256)))
    (tmp / "secret.txt").write_text("root:x:0:0:root:/root:/bin/bash\n")
    (tmp / "budget.toml").write_text('target = "platform_z"\n[sources.ground]\ninputs = ["ground_z"]\n'
                                     'file = "secret.txt"\n')
    for argv, said in [(["model", str(tmp / "zero.toml")], "/dev/zero: the model file is not a regular file"),
                       (["model", str(tmp / "binary.toml")], "the model file is not text (byte 0 is not UTF-8)"),
                       (["compare", "stanford_platform", str(data), "--map", "/dev/zero"],
                        "the channel map is not a regular file"),
                       (["budget", "stanford_platform", "--spec", str(tmp / "binary.toml")], "is not text"),
                       (["budget", "stanford_platform", "--spec", str(tmp / "budget.toml")],
                        "cannot read the ASD file")]:
        code, err = run(capsys, *argv)
        assert code == 2 and said in err and "root:x" not in err, (argv, err)


def test_an_unreachable_scheduler_is_said_in_time(files, capsys, monkeypatch):
    """`--scheduler tcp://127.0.0.1:1` had ended in an OSError traceback after 30 s."""
    import idworkbench.fitting.diagnose as diagnosis
    monkeypatch.setattr(diagnosis, "SCHEDULER_TIMEOUT", 1.0)
    _, data = files
    code, err = run(capsys, "diagnose", "stanford_platform", str(data), "--scheduler", "tcp://127.0.0.1:1")
    assert code == 2 and "cannot reach the Dask scheduler at tcp://127.0.0.1:1 within 1 s" in err


def test_a_small_plant_file_that_would_expand_to_gigabytes_is_refused(tmp_path, capsys):
    """A compressed .npz of 0.5 MB whose A would be 0.5 GiB of zeros: refused from the
    zip directory, before a byte of it is inflated."""
    path = tmp_path / "plant.npz"
    import zipfile
    header = np.lib.format.header_data_from_array_1_0(np.zeros((1, 1)))
    header["shape"] = (8192, 8192)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive, archive.open("A.npy", "w", force_zip64=True) as f:
        np.lib.format.write_array_header_1_0(f, header)
        zeros = bytes(2 ** 24)
        for _ in range(8192 * 8192 * 8 // len(zeros)):
            f.write(zeros)
    assert path.stat().st_size < 1e6
    assert main(["synthesize", str(path)]) == 2
    assert "array A holds 0.5 GiB, over the limit of 0.25 GiB (synthesis.plant.PLANT_BYTES)" in capsys.readouterr().err


@pytest.mark.parametrize("header, said", [
    ("# freq real imag coh\n# averages: ten\n", "tf.txt:2: averages 'ten'"),
    ("# freq real imag coh\n# averages: 0\n", "tf.txt:2: averages '0'"),
    ("# freq real imag coh\n", "a coherence column, but no number of averages"),
])
def test_text_headers_that_say_too_little_or_wrongly(tmp_path, header, said):
    """A malformed '# averages:' header had been ignored; a coherence column without
    one had been ignored too, and 1 % assumed without a word."""
    path = tmp_path / "tf.txt"
    path.write_text(header + "1 1 0 0.9\n2 1 0 0.9\n")
    with pytest.raises(iw.WorkbenchError, match=re.escape(said)):
        iw.load_measurement(path)


def test_an_assumed_uncertainty_is_said(tmp_path):
    path = tmp_path / "tf.txt"
    path.write_text("# freq real imag\n1 1 0\n2 1 0\n")
    assert "median uncertainty 1.00% (assumed: the file gives no coherence and averages)" in str(iw.load_measurement(path))


@pytest.mark.parametrize("line, said", [
    ("points = 1000000000", "at 'points': points = 1000000000 (expected a whole number of frequencies from 2 to 100000"),
    ("points = 1.5", "at 'points': points = 1.5"),
    ("band_hz = [10, 1]", "at 'band_hz': band_hz = [10, 1] (expected [low, high] in Hz, 0 < low < high)"),
    ("band_hz = 'wide'", "at 'band_hz'"),
    ("closed = 'yes'", "at 'closed': closed = yes (expected true or false)"),
])
def test_budget_spec_numbers_are_checked(tmp_path, capsys, line, said):
    spec = tmp_path / "budget.toml"
    spec.write_text(f'target = "platform_z"\n{line}\n[sources.ground]\ninputs = ["ground_z"]\nasd = 1e-9\n')
    assert main(["budget", "stanford_platform", "--spec", str(spec)]) == 2
    assert said in capsys.readouterr().err


def test_synthesis_and_blend_specifications_beyond_their_keys_and_limits_are_refused(tmp_path):
    """An unknown key in [synthesis] (it had been ignored), a weight of 300 poles and a
    blend noise of 300 poles (no FILTER_ORDER limit had held there): each a located
    error before any polynomial is formed."""
    from idworkbench.controls.blends import read_blend_spec
    from idworkbench.controls.spec import builtin_spec, read_spec
    text = builtin_spec("quad2005_control").read_text()
    (tmp_path / "keys.toml").write_text(text.replace("[synthesis]\n", "[synthesis]\nspeed = 2\n"))
    with pytest.raises(iw.ModelError, match=r"keys.toml.*'synthesis': unknown key\(s\) speed"):
        read_spec(tmp_path / "keys.toml")
    poles = "[" + ", ".join(["1.0"] * 300) + "]"
    (tmp_path / "weight.toml").write_text(text.replace("tst_x = 1.0", f"tst_x = {{ poles_hz = {poles} }}"))
    with pytest.raises(iw.ModelError, match=r"'performance.tst_x': the weight has 300 poles, over the limit of 64"):
        read_spec(tmp_path / "weight.toml")
    (tmp_path / "blend.toml").write_text(f"[sensors.a]\nnoise = {{ poles_hz = {poles} }}\n"
                                         "[sensors.b]\nnoise = { gain = 1.0 }\n")
    with pytest.raises(iw.ModelError, match=r"'sensors.a.noise': the noise has 300 poles, over the limit of 64"):
        read_blend_spec(tmp_path / "blend.toml")
    # true is no number, though Python counts it as 1 (a noise of gain = true had been designed on)
    (tmp_path / "true.toml").write_text("[sensors.a]\nnoise = { gain = true }\n[sensors.b]\nnoise = { gain = 1.0 }\n")
    with pytest.raises(iw.ModelError, match=r"true.toml at 'sensors.a.noise': the noise holds true or false"):
        read_blend_spec(tmp_path / "true.toml")
    (tmp_path / "pair.toml").write_text("[sensors.a]\nnoise = 1e-9\n[sensors.b]\nnoise = { gain = 1e-9, "
                                        "resonant_poles = [[1, true]] }\n")
    with pytest.raises(iw.ModelError, match=r"'sensors.b.noise': the noise holds true or false"):
        read_blend_spec(tmp_path / "pair.toml")


def test_an_address_of_3000_parts_through_extends_is_refused_at_once_and_shown_short():
    """On a model three `extends` deep each part of the address had been looked up in
    every file (over 60 s for 3000 parts); now only the first parts locate it, and the
    message shows its start (it had been 21 kB)."""
    import time
    address = ".".join(["stages"] * 3000)
    model = iw.load_model("quad2005_control")
    began = time.perf_counter()
    with pytest.raises(iw.ModelError) as err:
        model.with_values({address: 1.0})
    assert time.perf_counter() - began < 5.0          # a hang guard, not a timing: it takes milliseconds
    assert "no stage named 'stages'" in str(err.value) and len(str(err.value)) < 600
    assert "(20999 characters)" in str(err.value)


WRONG = [None, 3, "x", [], {}, [1, 2], float("nan"), object(), np.zeros((2, 2)), True]


def test_wrong_types_into_the_python_api_are_errors_that_name_the_argument():
    """Each entry point given a value of the wrong kind (None, a number, text, a list,
    a dict, NaN, an object, an array, True): 157 of 209 such calls had ended in an
    AttributeError, TypeError, IndexError or KeyError deep inside; each is now the
    project's own error (WorkbenchError, or the libraries' SynthesisError), before
    any work."""
    from idworkbench.controls.design import design_controller
    from idworkbench.data.noise_model import fit_asd
    from idworkbench.data.simulate import simulate_measurement
    from idworkbench.errors import user_errors
    from idworkbench.model.filters import Filter
    from idworkbench.system.blends import optimal_blend, sensor_correction
    from synthesis.design import synthesize, synthesize_robust
    model = iw.load_model("stanford_platform")
    system = iw.build(model)
    data = simulate_measurement(system, ["vc_v1"], ["geo_v1"], band_hz=(2, 20), averages=4, seed=1)
    pair = {"a": Filter(1e-9), "b": Filter(2e-9, (), (1.0,))}
    calls = {
        "compare(system)": lambda b: iw.compare(b, data), "compare(data)": lambda b: iw.compare(system, b),
        "diagnose(model)": lambda b: iw.diagnose(b, data), "diagnose(data)": lambda b: iw.diagnose(model, b),
        "fit_effects(data)": lambda b: iw.fit_effects(model, b, []),
        "run_loop(max_steps)": lambda b: iw.run_loop(model, data, max_steps=0 if type(b) is int else b),
        "build": iw.build, "freeze_design": iw.freeze_design, "load_model": iw.load_model,
        "with_values": lambda b: model.with_values([] if isinstance(b, dict) else b),
        "optimal_blend": optimal_blend, "optimal_blend(noise)": lambda b: optimal_blend({"a": Filter(1e-9), "b": b}),
        "optimal_blend(band)": lambda b: optimal_blend(
            pair, objective="h2", band_hz=[2, 1] if b is None or isinstance(b, list) and len(b) == 2 else b),
        "optimal_blend(objective)": lambda b: optimal_blend(pair, objective=b),
        "sensor_correction": lambda b: sensor_correction(b, Filter(1e-9)),
        "fit_asd": lambda b: fit_asd(b, [1, 2, 3]) if not isinstance(b, list) else fit_asd([1, 2, 3], {}),
        "synthesize": synthesize, "synthesize_robust": synthesize_robust, "design_controller": design_controller,
    }
    leaks = []
    for name, call in calls.items():
        for value in WRONG:
            try:
                call(value)
            except user_errors():
                continue
            except Exception as exc:        # anything else is what this test is for
                leaks.append(f"{name} <- {value!r:.20}: {type(exc).__name__}: {exc}"[:160])
            else:
                leaks.append(f"{name} <- {value!r:.20}: accepted")
    assert leaks == [], leaks
