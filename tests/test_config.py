import pytest

from flowavoid.config import load_config, merge_config
from flowavoid.errors import ConfigError


def test_presets_load_and_validate():
    base = load_config(preset="baseline")
    assert base.flow.name == "farneback" and base.detection.name == "baseline" and base.planner.name == "baseline"
    assert base.preprocess.max_width is None  # the study processed native resolution
    default = load_config()
    assert default.name == "default"


def test_unknown_key_names_the_key(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[preprocess]\nmax_widht = 320\n")
    with pytest.raises(ConfigError) as err:
        load_config(p)
    assert err.value.key == "preprocess.max_widht"
    assert "unknown key" in str(err.value)


def test_bad_value_names_the_key(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[preprocess]\nmax_width = 3\n")
    with pytest.raises(ConfigError, match=r"preprocess\.max_width"):
        load_config(p)


def test_backend_params_validated_against_backend_settings(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('[flow]\nname = "farneback"\n[flow.params]\nnot_a_setting = 1\n')
    with pytest.raises(ConfigError) as err:
        load_config(p)
    assert err.value.key == "flow.params.not_a_setting"


def test_unknown_backend_lists_valid_names():
    with pytest.raises(ConfigError, match="flow.name: unknown flow backend 'nope'; expected one of: .*farneback"):
        load_config(overrides={"flow": {"name": "nope"}})


def test_file_base_and_override_order(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('base = "baseline"\n[preprocess]\nmax_width = 200\n')
    cfg = load_config(p, overrides={"preprocess": {"max_width": 100}})
    assert cfg.flow.name == "farneback" and cfg.preprocess.max_width == 100
    with pytest.raises(ConfigError, match="base: unknown preset"):
        p.write_text('base = "nope"\n')
        load_config(p)


def test_invalid_toml_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.toml")
    p = tmp_path / "bad.toml"
    p.write_text("[flow\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(p)


def test_changing_a_stage_name_drops_the_old_params():
    merged = merge_config({"flow": {"name": "dis", "params": {"preset": "medium"}}}, {"flow": {"name": "farneback"}})
    assert merged == {"flow": {"name": "farneback"}}
    swapped = merge_config({"flow": {"name": "dis", "params": {"preset": "medium"}}},
                           {"flow": {"name": "farneback", "params": {"levels": 4}}})
    assert swapped == {"flow": {"name": "farneback", "params": {"levels": 4}}}
    kept = merge_config({"flow": {"name": "dis", "params": {"preset": "medium"}}}, {"flow": {"params": {"finest_scale": 1}}})
    assert kept["flow"]["params"] == {"preset": "medium", "finest_scale": 1}


def test_cli_set_maps_onto_fields():
    from flowavoid.cli.common import build_overrides

    o = build_overrides(flow="farneback", max_width=0, sets=["flow.params.levels=4", "name=mine"])
    assert o == {"flow": {"name": "farneback", "params": {"levels": 4}}, "preprocess": {"max_width": None}, "name": "mine"}
    cfg = load_config(overrides=o)
    assert cfg.flow.params == {"levels": 4} and cfg.name == "mine"
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        build_overrides(sets=["oops"])


# --- hardening: bad input is one ConfigError, in bounded time and memory ----------------------


def test_set_conflicts_duplicates_and_limits():
    import time

    from flowavoid.cli.common import MAX_SET_VALUE_CHARS, parse_sets

    with pytest.raises(ConfigError, match="conflicts with --set flow="):
        parse_sets(["flow=dis", "flow.name=farneback"])
    with pytest.raises(ConfigError, match="given twice"):
        parse_sets(["flow.name=dis", "flow.name=farneback"])
    with pytest.raises(ConfigError, match="given twice"):
        parse_sets(["flow.name.x=1", "flow.name=farneback"])
    with pytest.raises(ConfigError, match="dotted key"):
        parse_sets(["flow..name=dis"])
    with pytest.raises(ConfigError, match="dotted key"):
        parse_sets(["=dis"])
    t0 = time.process_time()
    with pytest.raises(ConfigError, match=f"at most {MAX_SET_VALUE_CHARS}"):
        parse_sets(["flow.name=" + "[" * 100_000])
    assert time.process_time() - t0 < 5.0  # bounded: the value is refused before it is parsed
    with pytest.raises(ConfigError, match="nested too deeply"):
        parse_sets(["flow.name=" + "[" * 2000 + "]" * 2000])
    assert parse_sets(["a.b=[1, 2]", "a.c=x y"]) == {"a": {"b": [1, 2], "c": "x y"}}


def test_config_file_must_be_regular_utf8_shallow_toml(tmp_path):
    import os

    bad = tmp_path / "latin1.toml"
    bad.write_bytes(b"name = \"caf\xe9\"\n")
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_config(bad)
    deep = tmp_path / "deep.toml"
    deep.write_text("x = " + "[" * 3000 + "]" * 3000 + "\n")
    with pytest.raises(ConfigError, match="nested too deeply"):
        load_config(deep)
    nested = tmp_path / "nested.toml"
    nested.write_text("x = " + "[" * 20 + "]" * 20 + "\n")
    with pytest.raises(ConfigError, match="levels deep"):
        load_config(nested)
    fifo = tmp_path / "config.fifo"
    os.mkfifo(fifo)
    with pytest.raises(ConfigError, match="special file"):
        load_config(fifo)  # would block for ever if it were opened
    with pytest.raises(ConfigError, match="is a folder"):
        load_config(tmp_path)


def test_durations_must_be_finite():
    from flowavoid.cli.common import MAX_DURATION_S, check_finite

    assert check_finite(None, "--seconds") is None
    for bad in (float("inf"), float("nan"), 0.0, -1.0, MAX_DURATION_S * 2):
        with pytest.raises(ConfigError, match="--max-time: expected a finite value"):
            check_finite(bad, "--max-time")


def test_a_builtin_module_that_fails_to_import_is_an_error_not_a_drop():
    from flowavoid.registry import BuiltinImportError, Registry

    missing = Registry("widget", builtin_modules=("flowavoid.no_such_module",))
    with pytest.raises(BuiltinImportError, match="flowavoid.no_such_module failed to import"):
        missing.names()
    broken = Registry("widget", builtin_modules=("json", "flowavoid._no_such_package.module"))
    with pytest.raises(BuiltinImportError):
        "x" in broken  # noqa: B015 - the lookup itself must raise


def test_every_registry_loads_all_its_builtins():
    from flowavoid.cli.app import registries
    from flowavoid.io.base import DATASET_FORMATS
    from flowavoid.io.datasets import FLOW_FORMATS, FORMATS, MASK_FORMATS

    for role, registry in {**registries(), "dataset": DATASET_FORMATS}.items():
        assert len(registry) > 0, role
    assert sorted(FORMATS) == DATASET_FORMATS.names()
    assert sorted(FLOW_FORMATS) == sorted(n for n, c in DATASET_FORMATS.items() if c.kind in ("flow", "both"))
    assert sorted(MASK_FORMATS) == sorted(n for n, c in DATASET_FORMATS.items() if c.kind in ("mask", "both"))


def test_default_preset_has_the_near_field_settings_and_a_config_undoes_them():
    from flowavoid.pipeline import Pipeline
    from flowavoid.sim.executors import PipelineFactory

    default = Pipeline.from_preset("default")
    assert default.detector.settings.looming_min_texture == 1.0 and default.detector.settings.k_mad == 2.0  # tuned kept
    p = default.planner.settings
    assert (p.memory_looming_confidence, p.memory_looming_max_m, p.near_field.still_mps) == (0.2, 0.6, 0.05)
    assert p.unknown_ttc_urgency == 0.08 < p.clear_cost < 2 * p.unknown_ttc_urgency  # one box alone no longer turns it
    before = Pipeline.from_file("benchmarks/configs/before_near_field.toml")
    b = before.planner.settings
    assert before.detector.settings.looming_min_texture == 0.0
    assert b.memory_looming_confidence == b.looming_min_confidence and b.near_field.still_mps == 0.0
    assert b.unknown_ttc_urgency == 0.15
    assert before.detector.settings.k_mad == default.detector.settings.k_mad
    assert PipelineFactory()("default").planner.settings.near_field.still_mps == 0.05
    assert PipelineFactory()("baseline").config.planner.name == "baseline"
