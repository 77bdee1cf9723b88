from __future__ import annotations

import json

import pytest

from minerva_models import PRESETS, MinervaConfig, MinervaError, get_preset, scale_config


def test_defaults_validate_and_roundtrip_dict_json_yaml(tmp_path):
    cfg = get_preset("minerva-1m", head="l1", n_tasks=20, image_size=72, crop_size=64)
    assert MinervaConfig.from_dict(cfg.to_dict()) == cfg
    assert MinervaConfig.from_json(cfg.to_json()) == cfg
    assert MinervaConfig.from_yaml(cfg.to_yaml()) == cfg
    cfg.to_yaml(tmp_path / "m.yaml")
    cfg.to_json(tmp_path / "m.json")
    back = MinervaConfig.from_yaml(tmp_path / "m.yaml")
    assert back == cfg and isinstance(back.cnn_widths, tuple) and isinstance(back.views, tuple)
    assert MinervaConfig.from_json(str(tmp_path / "m.json")) == cfg
    assert json.loads(cfg.to_json())["cnn_widths"] == list(cfg.cnn_widths)


@pytest.mark.parametrize(
    "field, value, words",
    [
        ("crop_size", 200, "crop_size=200"),
        ("head", "diffusion", "head='diffusion'"),
        ("cnn_widths", (8, 16), "cnn_widths=(8, 16)"),
        ("cnn_blocks", (1, 0, 1, 1), "cnn_blocks=(1, 0, 1, 1)"),
        ("chunk_size", 0, "chunk_size=0"),
        ("n_tasks", 2.5, "n_tasks=2.5"),
        ("noise_temperature", -1.0, "noise_temperature=-1.0"),
        ("views", ("a", "a"), "views=('a', 'a')"),
        ("token_mixer", "conv", "token_mixer='conv'"),
        ("progress_head", "yes", "progress_head='yes'"),
    ],
)
def test_bad_field_names_field_and_value(field, value, words):
    with pytest.raises(MinervaError) as err:
        MinervaConfig(**{field: value})
    assert words in str(err.value) and "\n" not in str(err.value)


def test_attention_heads_must_divide_width():
    with pytest.raises(MinervaError, match="n_heads=5"):
        MinervaConfig(token_mixer="attention", head_width=96, n_heads=5)


def test_unknown_fields_and_presets_fail_with_one_line():
    with pytest.raises(MinervaError, match="unknown MinervaConfig field"):
        MinervaConfig.from_dict({"head": "l1", "widht": 3})
    with pytest.raises(MinervaError, match="unknown MinervaConfig field"):
        get_preset("minerva-0.5m", hed="l1")
    with pytest.raises(MinervaError, match="unknown preset 'minerva-2m'"):
        get_preset("minerva-2m")
    with pytest.raises(MinervaError, match="does not parse"):
        MinervaConfig.from_json("{not json")


def test_get_preset_overrides_leave_registry_untouched():
    cfg = get_preset("minerva-0.5m", head="l1", n_tasks=20, image_size=72, crop_size=64)
    assert (cfg.head, cfg.n_tasks, cfg.image_size, cfg.crop_size) == ("l1", 20, 72, 64)
    assert PRESETS["minerva-0.5m"].head == "flow" and PRESETS["minerva-0.5m"].n_tasks == 40


def test_scale_config_scales_widths_keypoints_head():
    base = get_preset("minerva-0.5m")
    half = scale_config(base, width=0.5)
    assert half.cnn_widths == (16, 32, 56, 80)
    assert half.n_keypoints == 24 and half.head_width == 48
    assert half.cnn_blocks == base.cnn_blocks and half.view_feature_dim == base.view_feature_dim
    vision_only = scale_config(base, width=1.0, vision=0.5)
    assert vision_only.cnn_widths == (16, 32, 56, 80) and vision_only.head_width == base.head_width
    # 32/64/112/160 x 0.66 = 21.1/42.2/73.9/105.6: multiples of 4 by default, of 8 when asked
    assert scale_config(base, width=0.66).cnn_widths == (20, 44, 72, 104)
    assert scale_config(base, width=0.66, channel_multiple=8).cnn_widths == (24, 40, 72, 104)
    assert scale_config(base, width=0.1, channel_multiple=8).cnn_widths == (4, 8, 8, 16)  # at least 4
    with pytest.raises(MinervaError, match="channel_multiple=0"):
        scale_config(base, width=0.5, channel_multiple=0)
    att = scale_config(get_preset("minerva-5m"), width=0.37)
    assert att.head_width % att.n_heads == 0
    with pytest.raises(MinervaError, match="width=0"):
        scale_config(base, width=0)
