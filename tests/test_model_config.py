"""Model configuration: presets, YAML round trip, strict keys, overrides, validation."""

import dataclasses

import pytest

from tgsformer_core.models.config import (
    ConfigError,
    TGSFormerConfig,
    apply_overrides,
    available_presets,
    config_from_dict,
    config_from_yaml,
    config_to_dict,
    config_to_yaml,
    load_preset,
)


def test_presets_load_with_paper_values():
    assert {"paper", "tiny"} <= set(available_presets())
    p = load_preset("paper")
    assert p.image_hw == (480, 640) and p.embed_dim == 96
    assert (p.image_encoder.backbone, p.image_encoder.width_coefficient, p.image_encoder.depth_coefficient) == ("efficientnet", 2.0, 3.1)
    assert p.image_encoder.lr_mult == 0.1
    assert p.depth_prior.source == "depth_anything" and p.depth_prior.vit_hidden_size == 768 and p.depth_prior.max_depth_m == 20.0
    assert p.lifter.grid_hw == (30, 40) and p.encoder_block.n_blocks == 2  # Table 3: GSE outputs 0, 1
    assert (p.temporal.mode, p.temporal.modulation) == ("dual", "v+a")
    assert (p.fusion.voxel_size_m, p.fusion.temperature, p.fusion.p, p.fusion.h_max) == (0.12, 0.2, 3.0, 3.0)
    t = load_preset("tiny")
    assert t.image_hw == (240, 320) and t.depth_prior.source == "sensor"
    # same architecture: only sizes differ
    assert (t.temporal.mode, t.temporal.modulation, t.fusion.voxel_size_m) == ("dual", "v+a", 0.12)


def test_yaml_round_trip(tmp_path):
    for name in ("paper", "tiny"):
        cfg = load_preset(name)
        config_to_yaml(cfg, tmp_path / f"{name}.yaml")
        assert config_from_yaml(tmp_path / f"{name}.yaml") == cfg
        assert config_from_dict(config_to_dict(cfg)) == cfg


def test_unknown_keys_are_rejected_by_name():
    with pytest.raises(ConfigError, match="unknown key 'embed_dims'"):
        config_from_dict({"embed_dims": 96})
    with pytest.raises(ConfigError, match=r"TGSFormerConfig\.temporal: unknown key 'heads'"):
        config_from_dict({"temporal": {"heads": 4}})


def test_apply_overrides_nested_and_validated():
    cfg = load_preset("tiny")
    new = apply_overrides(cfg, {"temporal.mode": "single", "lifter.grid_hw": (15, 20), "variant": "no_cavf"})
    assert new.temporal.mode == "single" and new.lifter.grid_hw == (15, 20) and new.variant == "no_cavf"
    assert cfg.temporal.mode == "dual"  # the input is not modified
    with pytest.raises(ConfigError, match="unknown key 'mdoe'"):
        apply_overrides(cfg, {"temporal.mdoe": "single"})
    with pytest.raises(ConfigError, match=r"TemporalConfig\.mode: expected one of \['none', 'single', 'dual'\], got 'triple'"):
        apply_overrides(cfg, {"temporal.mode": "triple"})
    with pytest.raises(ConfigError, match="is a section"):
        apply_overrides(cfg, {"temporal": "x"})


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"temporal.modulation": "k"}, r"TemporalConfig\.modulation"),
        ({"fusion.voxel_size_m": 0.0}, r"FusionConfig\.voxel_size_m: expected a finite number > 0, got 0"),
        ({"lifter.grid_hw": (7, 40)}, r"LifterConfig\.grid_hw: expected divisors of image_hw"),
        ({"temporal.n_heads": 5}, r"TemporalConfig\.n_heads: expected a divisor of embed_dim=48"),
        ({"n_classes": 10}, r"TGSFormerConfig\.n_classes: expected 12"),
        ({"lifter.scale_max_m": 0.005}, r"LifterConfig\.scale_max_m: expected > scale_min_m"),
        ({"image_encoder.pretrained_path": "weights.pt"}, r"pretrained_path: expected a local \*\.safetensors"),
        ({"depth_prior.input_hw": (100, 140)}, r"DepthPriorConfig\.input_hw: expected multiples of 14"),
        ({"variant": "fast"}, r"TGSFormerConfig\.variant"),
    ],
)
def test_invalid_values_name_the_field(overrides, message):
    with pytest.raises(ConfigError, match=message):
        apply_overrides(load_preset("tiny"), overrides)


def test_variant_switches():
    cfg = load_preset("tiny")
    assert cfg.uses_dte and cfg.uses_cavf
    assert not apply_overrides(cfg, {"variant": "tgsformer_c"}).uses_dte
    assert not apply_overrides(cfg, {"variant": "tgsformer_c"}).uses_cavf
    assert not apply_overrides(cfg, {"variant": "no_cavf"}).uses_cavf
    assert apply_overrides(cfg, {"variant": "no_temporal"}).uses_cavf
    assert not apply_overrides(cfg, {"temporal.mode": "none"}).uses_dte
    assert not apply_overrides(cfg, {"fusion.enabled": False}).uses_cavf


def test_every_field_is_documented():
    """Each config field has a docstring right under it (checked in the source)."""
    import inspect

    import tgsformer_core.models.config as C

    for cls in (C.ImageEncoderConfig, C.DepthPriorConfig, C.LifterConfig, C.EncoderBlockConfig, C.TemporalConfig, C.FusionConfig, C.MemoryConfig, C.SplatConfig, TGSFormerConfig):
        body = inspect.getsource(cls)
        for f in dataclasses.fields(cls):
            i = body.index(f"    {f.name}:")
            nxt = body[i:].splitlines()[1].strip()
            assert nxt.startswith('"""'), f"{cls.__name__}.{f.name} lacks a docstring"


def test_paper_preset_refuses_random_pretrained_parts():
    from tgsformer_core.models import TGSFormer

    cfg = load_preset("paper")
    assert cfg.allow_random_weights is False
    assert cfg.random_pretrained_parts() == ["image_encoder.pretrained_path", "depth_prior.local_path"]
    with pytest.raises(ConfigError, match=r"depth_prior\.local_path is null") as e:
        TGSFormer(cfg)
    assert "image_encoder.pretrained_path is null" in str(e.value) and "allow_random_weights" in str(e.value)
    # one part given, the other still random: the message names only the missing one
    half = apply_overrides(cfg, {"image_encoder.pretrained_path": "/nowhere/b7.safetensors"})
    assert half.random_pretrained_parts() == ["depth_prior.local_path"]
    with pytest.raises(ConfigError, match="depth_prior.local_path") as e:
        half.check_pretrained_weights()
    assert "image_encoder.pretrained_path is null" not in str(e.value)
    apply_overrides(cfg, {"allow_random_weights": True}).check_pretrained_weights()  # allowed on purpose
    load_preset("tiny").check_pretrained_weights()  # no pretrained parts: nothing to refuse
