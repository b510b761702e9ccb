"""The feature grammar: parsed by hand (never evaluated), one formula for numpy and CasADi, text round trip."""

import json

import casadi as ca
import numpy as np
import pytest

from sindyc_ev.identification.expressions import ExpressionError, from_function, parse, parse_list

ENV = {"h1_v": np.linspace(0.1, 3.0, 7), "u_v": np.linspace(-1.0, 1.0, 7)}
TEXTS = [
    "sqrt(h1_v)",
    "h1_v*u_v",
    "exp(-h1_v/2)",
    "-h1_v^2 + 3*u_v - 1.5e-3",
    "2^-h1_v",
    "smooth_sqrt(u_v, 0.01) * smooth_abs(u_v - h1_v, 0.1)",
    "arctan2(u_v, h1_v) + fmax(u_v, 0) - fmin(h1_v, 1) + abs(u_v)",
    "tanh(h1_v) * sinh(u_v) / cosh(u_v) + log(h1_v) - tan(u_v / 4) + cos(h1_v) * sin(u_v)",
    "h1_v ** 3 / (1 + h1_v)",
]


@pytest.mark.parametrize("text", TEXTS)
def test_numpy_casadi_and_text_agree(text):
    e = parse(text, ["h1_v", "u_v"])
    back = parse(e.text())
    assert back == e  # the stored text parses to the same tree
    value = e.evaluate(ENV)
    sym = {n: ca.SX.sym(n) for n in ENV}
    f = ca.Function("f", list(sym.values()), [e.evaluate(sym)])
    for k in range(7):
        np.testing.assert_allclose(float(f(ENV["h1_v"][k], ENV["u_v"][k])), value[k], rtol=1e-12, atol=1e-14)
    traced = from_function(lambda v: e.evaluate(v), ["h1_v", "u_v"])  # the smath tracer agrees too
    np.testing.assert_allclose(traced.evaluate(ENV), value, rtol=1e-12, atol=1e-14)


def test_precedence_is_the_usual_one():
    env = {"x": np.float64(2.0)}
    assert float(parse("-x^2").evaluate(env)) == -4.0
    assert float(parse("2^3^2").evaluate(env)) == 512.0
    assert float(parse("1 - 2 - 3").evaluate(env)) == -4.0
    assert float(parse("8 / 2 / 2").evaluate(env)) == 2.0
    assert float(parse("2 * x + 1").evaluate(env)) == 5.0


@pytest.mark.parametrize(
    "text, message",
    [
        ("__import__('os').system('true')", 'unexpected "\'" at character 12'),
        ("h1_v.real", "unexpected '.' at character 5"),
        ("h1_v +* 2", "unexpected '\\*' at character 7"),
        ("lambda: 1", "unexpected ':'"),
        ("exp", "function 'exp' needs its argument"),
        ("exp(1, 2)", "exp takes 1 argument"),
        ("smooth_sqrt(h1_v, u_v)", "width of smooth_sqrt must be a number > 0"),
        ("h1_v[0]", "unexpected '\\['"),
        ("(" * 60 + "h1_v" + ")" * 60, "nested deeper than"),
        ("x" * 401, "longer than 400 characters"),
        ("sqrt(h9)", "unknown name 'h9'"),
    ],
)
def test_bad_text_is_refused_naming_the_token(text, message):
    with pytest.raises(ExpressionError, match=message):
        parse(text, ["h1_v", "u_v"])


def test_lists_split_at_top_level_commas():
    got = [t for t, _ in parse_list("sqrt(h1_v), arctan2(u_v, h1_v) ,exp(-u_v/2)", ["h1_v", "u_v"])]
    assert got == ["sqrt(h1_v)", "arctan2(u_v, h1_v)", "exp(-u_v/2)"]


def test_a_surrogate_file_with_code_in_an_expression_is_refused(tmp_path):
    """The expression of a surrogate file is data: parsed by the grammar, never executed."""
    from sindyc_ev.identification.export import SurrogateFileError, load_surrogate, surrogate_to_dict
    from sindyc_ev.identification.features import ExpressionFeature, product_spec
    from sindyc_ev.identification.surrogate import Surrogate

    spec, _ = product_spec([ExpressionFeature("sqrt(a)")], ["a", "u"], np.array([1.0, 0.0]), np.array([1.0, 1.0]))
    sur = Surrogate(
        kind="continuous",
        dt_s=0.1,
        state_names=["a"],
        input_names=["u"],
        learned_state_names=["a"],
        library_state_names=["a"],
        features=spec,
        coef=[[-0.5]],
        x_center=[1.0],
        x_scale=[1.0],
        u_scale=[1.0],
        y_scale=[1.0],
        library="linear+features",
        x0=[1.0],
        system={"name": "toy", "source": "test", "params": {}},
    )
    data = surrogate_to_dict(sur)
    path = tmp_path / "s.json"
    path.write_text(json.dumps(data))
    assert float(load_surrogate(path).rhs(np.array([4.0]), np.array([0.0]))[0]) == pytest.approx(-1.0)
    marker = tmp_path / "ran"
    data["library"]["expression_features"]["expressions"] = [f"__import__('pathlib').Path('{marker}').touch()"]
    path.write_text(json.dumps(data))
    with pytest.raises(
        SurrogateFileError, match=r"expressions\[0\]' is not a feature expression: unexpected \"'\" at character 12"
    ):
        load_surrogate(path)
    assert not marker.exists()
