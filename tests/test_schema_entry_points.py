"""A setting declared once reaches every entry point: a field added to AlgoConfig (in a test
subclass) is a command-line flag, a config-file key and a sweep axis with no other edit, and a
bad value is refused with the same one-line message at all three."""

from dataclasses import dataclass

import pytest

from iql_torch.cli.options import UsageError, build_parser, command_options, option_help, resolve_options
from iql_torch.core.schema import setting
from iql_torch.experiments import ConfigError, parse_sweep, plan_shards
from iql_torch.learn import AlgoConfig


@dataclass(frozen=True)
class TemperedConfig(AlgoConfig):
    """AlgoConfig with one more learner field."""

    temperature: float = setting(1.0, help="a test-only temperature", bounds="(0, 10]", metavar="T")


MESSAGE = "temperature must be a number in (0, 10], got 20.5"


@pytest.fixture(scope="module")
def options():
    return command_options(TemperedConfig)


def test_the_new_field_is_checked_by_the_config_class_itself():
    assert TemperedConfig(temperature=2).temperature == 2.0
    with pytest.raises(ValueError) as e:
        TemperedConfig(temperature=20.5)
    assert str(e.value) == MESSAGE


def test_the_new_field_is_a_flag_with_its_help_and_default(options):
    opt = next(o for o in options["train"] if o.flag == "--temperature")
    assert (opt.default, opt.metavar, option_help(opt)) == (1.0, "T", "a test-only temperature (default: 1.0)")
    assert all("--temperature" in [o.flag for o in options[c]] for c in ("reproduce", "train", "bench-maps", "demo"))
    assert vars(build_parser(options).parse_args(["train", "--temperature", "2.5"]))["temperature"] == 2.5
    with pytest.raises(UsageError) as e:
        build_parser(options).parse_args(["train", "--temperature", "20.5"])
    assert str(e.value) == f"argument --temperature: {MESSAGE} (see 'iql-torch train --help')"
    with pytest.raises(UsageError, match="unrecognized arguments: --temperature"):  # the declaration did it
        build_parser().parse_args(["train", "--temperature", "2.5"])


def test_the_new_field_is_a_config_file_key(options, tmp_path):
    good, bad = tmp_path / "good.toml", tmp_path / "bad.toml"
    good.write_text("temperature = 2.5\n")
    bad.write_text("temperature = 20.5\n")
    opts, from_file = resolve_options("train", {}, str(good), options=options)
    assert (opts["temperature"], from_file) == (2.5, ["temperature"])
    assert resolve_options("train", {}, None, options=options)[0]["temperature"] == 1.0
    with pytest.raises(ConfigError) as e:
        resolve_options("train", {}, str(bad), options=options)
    assert str(e.value) == f"{bad}: option temperature: {MESSAGE}"


def test_the_new_field_is_a_sweep_axis_that_reaches_each_shards_config():
    spec = parse_sweep({"maps": ["shipped:empty-8-8"], "rows": 1, "temperature": [0.5, 2.0]}, "s.toml",
                       algo_cls=TemperedConfig)
    assert spec.axes == {"temperature": (0.5, 2.0)}
    shards = plan_shards(spec)
    assert [(s.overrides, s.settings["config"]["temperature"]) for s in shards] == \
        [({"temperature": 0.5}, 0.5), ({"temperature": 2.0}, 2.0)]
    assert shards[0].settings["config"]["alpha"] == AlgoConfig().alpha  # the rest of the config as before
    with pytest.raises(ConfigError) as e:
        parse_sweep({"maps": ["shipped:empty-8-8"], "temperature": [1.0, 20.5]}, "s.toml", algo_cls=TemperedConfig)
    assert str(e.value) == f"s.toml: key 'temperature': {MESSAGE}"
    with pytest.raises(ConfigError, match="unknown key 'temperature'"):
        parse_sweep({"maps": ["shipped:empty-8-8"], "temperature": 2.0}, "s.toml")


def test_every_declared_sweepable_learner_setting_is_an_axis():
    spec = parse_sweep({"maps": ["shipped:empty-8-8"], "rows": 1, "planning_steps": [0, 3], "q_init": "octile"})
    shards = plan_shards(spec)
    assert [(s.settings["config"]["planning_steps"], s.settings["config"]["q_init"]) for s in shards] == \
        [(0, "octile"), (3, "octile")]
    assert [s.overrides for s in shards] == [{"planning_steps": 0}, {"planning_steps": 3}]


def test_a_reproduction_takes_the_learner_and_budget_settings_as_declared():
    from iql_torch.core.schema import cli_options, spec_of
    from iql_torch.experiments import ReproduceSettings
    from iql_torch.train import TrainSettings

    rep = ReproduceSettings()
    for cls in (AlgoConfig, TrainSettings):
        for o in cli_options(cls):
            key = o.flag[2:].replace("-", "_")
            s = spec_of(ReproduceSettings, key)
            assert (s.help, s.bounds, s.choices, getattr(rep, key)) == (o.spec.help, o.spec.bounds, o.spec.choices,
                                                                         o.default), key
    with pytest.raises(ValueError, match=r"^trace_lambda must be a number in \[0, 1\], got 2$"):
        ReproduceSettings(trace_lambda=2)
