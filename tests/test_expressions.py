import math

import pytest

from idworkbench.errors import ModelError
from idworkbench.model.expressions import evaluate, evaluate_parameters, names


def test_arithmetic_functions_and_constants():
    assert evaluate("0.5*(2*pi*f)**2*m", {"f": 2.33, "m": 22.11}) == pytest.approx(
        0.5 * (2 * math.pi * 2.33) ** 2 * 22.11, rel=1e-15)
    assert evaluate("sqrt(L**2 - (a - b)**2)", {"L": 0.445, "a": 0.25, "b": 0.09}) == pytest.approx(
        math.sqrt(0.445 ** 2 - 0.16 ** 2), rel=1e-15)
    assert evaluate("-x + max(1, 2) % 3", {"x": 1}) == 1.0
    assert names("a*sin(b) + pi") == {"a", "b"}


def test_parameters_refer_to_each_other_in_any_order():
    values = evaluate_parameters({"mass": "fmass", "fmass": "2*base", "base": 11})
    assert values == {"mass": 22.0, "fmass": 22.0, "base": 11.0}


@pytest.mark.parametrize("text", [
    "__import__('os').system('true')", "x.real", "[1, 2]", "lambda: 1", "open('f')",
    "x if x else 1", "'text'", "1 < 2", "f(x=1)",
])
def test_code_is_refused(text):
    with pytest.raises(ModelError):
        evaluate(text, {"x": 1.0})


def test_unknown_name_and_cycles_are_located():
    with pytest.raises(ModelError, match="unknown parameter 'fmas'") as err:
        evaluate_parameters({"mass": "fmas + 1", "fmass": 1})
    assert err.value.key == "parameters.mass"
    with pytest.raises(ModelError, match="cycle: a -> b -> a"):
        evaluate_parameters({"a": "b", "b": "a"})


def test_math_errors_are_model_errors():
    with pytest.raises(ModelError, match="cannot be evaluated"):
        evaluate("1/(x - x)", {"x": 2.0})
    with pytest.raises(ModelError, match="cannot be evaluated"):
        evaluate("sqrt(-1)", {})
