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
