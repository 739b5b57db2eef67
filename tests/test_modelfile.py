"""The model file format: round trips, and errors that say where and what."""

import pytest

import idworkbench as iw
from idworkbench.errors import ModelError

BASE = """\
[model]
name = "bad"

[parameters]
m = 2.0

[stages.ground]
fixed = true

[stages.bob]
mass = "m"
inertia = [0.01, 0.01, 0.01]
position = [0, 0, -1]

[springs.w1]
kind = "wire"
upper_stage = "ground"
upper_position = [0, 0.1, 0]
lower_stage = "bob"
lower_position = [0, 0.1, 0]
stiffness = 1e5

[springs.w2]
kind = "wire"
upper_stage = "ground"
upper_position = [0, -0.1, 0]
lower_stage = "bob"
lower_position = [0, -0.1, 0]
stiffness = 1e5
"""


def line_of(text, fragment):
    return next(i for i, line in enumerate(text.splitlines(), 1) if fragment in line)


def test_base_text_is_a_valid_model():
    model = iw.read_model(BASE, "bob.toml")
    assert model.get("stages.bob.mass") == 2.0


@pytest.mark.parametrize("old, new, key, fragment, said", [
    ("mass = \"m\"", "masse = 3", "stages.bob.masse", "masse = 3", "unknown key 'masse'"),
    ("mass = \"m\"", "mass = \"mm * 2\"", "stages.bob.mass", "mass = \"mm * 2\"",
     "unknown parameter 'mm'"),
    ("mass = \"m\"", "mass = -3", "stages.bob.mass", "mass = -3", "not positive"),
    ("mass = \"m\"", "mass = true", "stages.bob.mass", "mass = true", "not a number"),
    ("inertia = [0.01, 0.01, 0.01]", "inertia = [0.01, 0.01]", "stages.bob.inertia",
     "inertia = [0.01, 0.01]", "has 2 entries"),
    ("inertia = [0.01, 0.01, 0.01]", "inertia = [0.01, -0.01, 0.01]", "stages.bob.inertia",
     "inertia = [0.01, -0.01", "not positive definite"),
    ("inertia = [0.01, 0.01, 0.01]", "inertia = [0.01, 0.01, 0.05]", "stages.bob.inertia",
     "inertia = [0.01, 0.01, 0.05]", "triangle inequality"),
    ("lower_stage = \"bob\"\nlower_position = [0, 0.1, 0]", "lower_stage = \"bobb\"\nlower_position = [0, 0.1, 0]",
     "springs.w1.lower_stage", "lower_stage = \"bobb\"", "unknown stage 'bobb'"),
    ("kind = \"wire\"\nupper_stage = \"ground\"\nupper_position = [0, 0.1, 0]",
     "kind = \"spring\"\nupper_stage = \"ground\"\nupper_position = [0, 0.1, 0]",
     "springs.w1.kind", "kind = \"spring\"", "kind 'spring' is not known"),
    ("stiffness = 1e5\n\n[springs.w2]", "\n[springs.w2]", "springs.w1.stiffness",
     "[springs.w1]", "axial stiffness is not given"),
    ("position = [0, 0, -1]", "position = \"below\"", "stages.bob.position", "position = \"below\"",
     "is not an array"),
    ("mass = \"m\"", "mass = \"m; import os\"", "stages.bob.mass", "mass = \"m; import os\"",
     "cannot parse"),
])
def test_bad_input_names_file_key_line_and_expectation(old, new, key, fragment, said):
    text = BASE.replace(old, new, 1)
    assert text != BASE
    with pytest.raises(ModelError) as err:
        iw.read_model(text, "bob.toml")
    e = err.value
    assert said in str(e)
    assert e.file == "bob.toml" and e.key == key
    assert e.line == line_of(text, fragment)
    assert f"bob.toml:{e.line}" in str(e)


def test_missing_field_names_the_table():
    text = BASE.replace("upper_position = [0, 0.1, 0]\n", "", 1)
    with pytest.raises(ModelError, match="missing field 'upper_position'") as err:
        iw.read_model(text, "bob.toml")
    assert err.value.key == "springs.w1" and err.value.line == line_of(text, "[springs.w1]")


def test_invalid_toml_reports_its_line():
    with pytest.raises(ModelError, match="not valid TOML") as err:
        iw.read_model(BASE + "\nmass = = 3\n", "bob.toml")
    assert err.value.line == len((BASE + "\nmass = = 3\n").splitlines())


def test_unknown_file_or_builtin():
    with pytest.raises(ModelError, match="quad2005"):
        iw.load_model("no_such_model")


@pytest.mark.parametrize("name", ["quad2005", "platform"])
def test_builtin_round_trip(name, tmp_path):
    model = iw.load_model(name)
    again = iw.read_model(iw.write_model(model))
    assert again == model
    path = iw.save_model(model, tmp_path / f"{name}.toml")
    assert iw.load_model(path) == model
    with pytest.raises(FileExistsError):
        iw.save_model(model, path)          # never overwrite a user's file


def test_a_file_the_run_wrote_itself_is_replaced_whole(tmp_path):
    """The loop's model after each step replaces the one it wrote at the step before, in
    one rename (no partial file left beside it)."""
    first, second = iw.load_model("quad2005"), iw.load_model("quad2005").with_values({"parameters.m_tst": 40.0},
                                                                                        recut=True)
    path = iw.save_model(first, tmp_path / "loop.toml")
    iw.save_model(second, path, replace_own=True)
    assert iw.load_model(path) == second and sorted(p.name for p in tmp_path.iterdir()) == ["loop.toml"]


def test_python_built_model_round_trips_and_equals_the_file_version():
    model = iw.Model(
        name="bad", parameters={"m": 2.0},
        stages={"ground": iw.Stage(fixed=True),
                "bob": iw.Stage(mass="m", inertia=(0.01, 0.01, 0.01), position=(0.0, 0.0, -1.0))},
        springs={f"w{i}": iw.Wire(upper_stage="ground", upper_position=(0.0, y, 0.0),
                                  lower_stage="bob", lower_position=(0.0, y, 0.0), stiffness=1e5)
                 for i, y in ((1, 0.1), (2, -0.1))})
    assert iw.read_model(iw.write_model(model)) == model
    assert iw.read_model(BASE) == model


