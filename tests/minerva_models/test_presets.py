from __future__ import annotations

import pytest

from minerva_models import PRESET_PARAMS, PRESETS, MinervaPolicy, count_parameters, get_preset


@pytest.mark.parametrize("name", list(PRESETS))
def test_every_preset_builds_and_hits_the_paper_count(name):
    for head in ("flow", "l1"):
        policy = MinervaPolicy(get_preset(name, head=head), seed=0)
        counts = count_parameters(policy)
        assert abs(counts["total"] / PRESET_PARAMS[name] - 1) < 0.02, (name, head, counts)
        assert counts["total"] == counts["vision"] + counts["head"] + counts["conditioning"]
        assert counts["total"] == sum(p.numel() for p in policy.parameters()) - counts["progress"]
        assert 0 < counts["progress"] < 9000  # training-only head, excluded from total
        assert count_parameters(policy.config) == counts  # counting a config builds on the meta device


def test_paper_structure_of_the_family():
    assert PRESETS["minerva-0.5m"].cnn_widths == (32, 64, 112, 160)
    assert (PRESETS["minerva-0.5m"].n_keypoints, PRESETS["minerva-0.5m"].head_width) == (48, 96)
    assert PRESETS["minerva-1m"].cnn_widths == (40, 80, 160, 224)
    assert (PRESETS["minerva-1m"].n_keypoints, PRESETS["minerva-1m"].head_width) == (64, 128)
    assert abs(count_parameters(PRESETS["minerva-1m"])["vision"] / 0.49e6 - 1) < 0.05
    assert PRESETS["minerva-5m"].token_mixer == "attention" and PRESETS["minerva-5m"].adaln == "shared"
    assert PRESETS["minerva-10m"].adaln == "per_block"
    for name in ("minerva-0.09m", "minerva-0.24m", "minerva-0.5m", "minerva-1m"):
        assert PRESETS[name].noise_temperature == 0.85 and PRESETS[name].token_mixer == "mlp"


def test_count_does_not_depend_on_image_size_and_weakly_on_tasks():
    base = count_parameters(get_preset("minerva-0.5m"))["total"]
    assert count_parameters(get_preset("minerva-0.5m", image_size=72, crop_size=64))["total"] == base
    fewer = count_parameters(get_preset("minerva-0.5m", n_tasks=20))["total"]
    assert base - fewer == 20 * PRESETS["minerva-0.5m"].task_embed_dim


def test_a_model_mapping_starts_from_its_base_preset():
    from minerva_models import MinervaError, config_from_mapping

    chunk8 = config_from_mapping({"base": "minerva-0.5m", "chunk_size": 8})
    assert chunk8 == get_preset("minerva-0.5m").replace(chunk_size=8)  # only the named field differs
    for data, match in [
        ({"chunk_size": 8}, "names no base: preset"),
        ({"base": "minerva-7b"}, "unknown preset"),
        ({"base": "minerva-0.5m", "chunk": 8}, "unknown MinervaConfig field"),
    ]:
        with pytest.raises(MinervaError, match=match) as err:
            config_from_mapping(data)
        assert "\n" not in str(err.value)
