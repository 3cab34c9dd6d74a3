"""iql_torch.core.schema: one declaration per setting, read by every entry point."""

import dataclasses
import subprocess
import sys

import pytest

from iql_torch.core.schema import (
    SettingError, check_axis, check_fields, check_table, check_value, cli_options, setting, specs,
)


@dataclasses.dataclass(frozen=True)
class Learn:
    """A settings class as the package's are declared."""

    alpha: float = setting(0.1, help="learning rate", bounds="(0, 1]")
    steps: int = setting(0, help="planning steps", bounds="[0, inf)", metavar="N")
    rule: str = setting("q", help="update rule", choices=("q", "sarsa"))
    cap: "int | None" = setting(None, kind="int", help="step cap", bounds="[1, inf)")
    q0: "float | str" = setting(0.0, help="initial Q", choices=("octile",), aliases={"zero": 0.0})
    label: str = setting("x", help="a label", cli=False)

    def __post_init__(self):
        check_fields(self)


@pytest.mark.parametrize("name, value, message", [
    ("alpha", 1.5, "alpha must be a number in (0, 1], got 1.5"),
    ("alpha", 0, "alpha must be a number in (0, 1], got 0"),
    ("alpha", "0.1", "alpha must be a number in (0, 1], got the string '0.1'"),
    ("alpha", True, "alpha must be a number in (0, 1], got True"),
    ("alpha", float("nan"), "alpha must be a number in (0, 1], got nan"),
    ("alpha", 1e-46, "alpha = 1e-46 is too small for float32"),
    ("steps", -1, "steps must be an integer >= 0, got -1"),
    ("steps", 2.0, "steps must be an integer >= 0, got 2.0"),
    ("steps", 2**63, "steps must be an integer >= 0 in the int64 range, got 9223372036854775808"),
    ("rule", "expected", "rule must be one of q, sarsa, got the string 'expected'"),
    ("cap", 0, "cap must be None or an integer >= 1, got 0"),
    ("q0", "exact", "q0 must be a number or one of octile, zero, got the string 'exact'"),
])
def test_a_bad_value_is_one_line_naming_the_setting_and_what_it_may_be(name, value, message):
    with pytest.raises(SettingError) as e:
        Learn(**{name: value})
    assert str(e.value).startswith(message) and "\n" not in str(e.value)


def test_values_are_converted_as_declared():
    c = Learn(alpha=1, q0="zero", cap=None)
    assert (c.alpha, type(c.alpha), c.q0, c.cap) == (1.0, float, 0.0, None)
    assert Learn(q0="octile").q0 == "octile"


def test_command_line_words_parse_to_the_same_values_and_messages():
    assert check_value(Learn, "steps", " 7 ", text=True) == 7
    assert check_value(Learn, "cap", "none", text=True) is None
    assert check_value(Learn, "q0", "-2.5", text=True) == -2.5
    with pytest.raises(SettingError, match=r"^alpha must be a number in \(0, 1\], got 1.5$"):
        check_value(Learn, "alpha", "1.5", text=True)
    with pytest.raises(SettingError, match=r"^steps must be an integer >= 0, got '1.5'$"):
        check_value(Learn, "steps", "1.5", text=True)
    with pytest.raises(SettingError, match="got '٣'"):  # other scripts' digits are not numbers here
        check_value(Learn, "steps", "٣", text=True)


def test_cli_options_follow_the_fields():
    opts = {o.name: o for o in cli_options(Learn, defaults={"alpha": 0.2})}
    assert list(opts) == ["alpha", "steps", "rule", "cap", "q0"]  # label: cli=False
    assert [o.flag for o in opts.values()] == ["--alpha", "--steps", "--rule", "--cap", "--q0"]
    assert opts["alpha"].default == 0.2 and opts["alpha"].help == "learning rate (default: 0.2)"
    assert opts["rule"].help == "update rule (choices: q, sarsa; default: q)"
    assert opts["cap"].help == "step cap" and opts["steps"].metavar == "N"
    assert opts["steps"].parse("3") == 3 and opts["steps"].parse(3) == 3


def test_config_table_and_sweep_axis_share_the_message():
    assert check_table(Learn, {"steps": 4, "rule": "sarsa"}) == {"steps": 4, "rule": "sarsa"}
    with pytest.raises(SettingError, match=r"^f.toml: unknown option 'nope' \(known: alpha, cap, label, q0, rule, steps\)$"):
        check_table(Learn, {"nope": 1}, "f.toml")
    with pytest.raises(SettingError, match=r"^f.toml: option alpha: alpha must be a number in \(0, 1\], got 2$"):
        check_table(Learn, {"alpha": 2}, "f.toml")
    assert check_axis(Learn, "rule", ["q", "sarsa"]) == ("q", "sarsa")
    with pytest.raises(SettingError, match=r"^alpha must be a number in \(0, 1\], got 2$"):
        check_axis(Learn, "alpha", [0.1, 2])
    with pytest.raises(SettingError, match="an empty list"):
        check_axis(Learn, "alpha", [])


def test_specs_list_only_declared_fields_with_their_defaults():
    @dataclasses.dataclass
    class Mixed:
        plain: int = 3
        declared: int = setting(4, help="d")
    assert {k: d for k, (_, d) in specs(Mixed).items()} == {"declared": 4}
    with pytest.raises(ValueError, match="bounds must look like"):
        setting(1, help="x", bounds="0..1")


def test_the_schema_imports_no_torch():
    code = "import sys, iql_torch.core.schema; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_bounds_keep_their_written_form_and_exact_integers():
    @dataclasses.dataclass
    class Budget:
        n: "int | None" = setting(None, kind="int", help="budget", bounds="[1, 2**62]")
    assert check_value(Budget, "n", 2**62) == 2**62
    with pytest.raises(SettingError, match=r"^n must be None or an integer in \[1, 2\*\*62\], got 4611686018427387905$"):
        check_value(Budget, "n", 2**62 + 1)
