"""python -m mmil.policies.summary: parameter counts per component."""

import pytest

from mmil.policies import DiffusionPolicy, PolicyConfig
from mmil.policies.summary import component_counts, main


def test_paper_preset_counts_match_the_reference_figures():
    counts = component_counts(DiffusionPolicy(PolicyConfig.preset("paper", method="original")))
    assert abs(counts["vision (trunks)"] - 22.4e6) < 0.2e6  # two ResNet18-GN trunks
    assert abs(counts["unet"] - 67e6) < 1e6  # 64-d features per camera


def test_resnet_trunk_uses_group_norm_instead_of_batch_norm():
    from torch import nn

    from mmil.policies import resnet18_gn_trunk

    kinds = {type(m) for m in resnet18_gn_trunk().modules()}
    assert nn.GroupNorm in kinds and nn.BatchNorm2d not in kinds


def test_paper_unet_with_512_d_features_is_about_93m():
    cfg = PolicyConfig.preset("paper", method="original", pooling="avgpool", feature_dim=512)
    assert abs(component_counts(DiffusionPolicy(cfg))["unet"] - 93e6) < 1e6


def test_cpu_preset_is_about_five_million_parameters():
    counts = component_counts(DiffusionPolicy(PolicyConfig.preset("cpu", method="original")))
    assert 4.5e6 < counts["total"] < 6.5e6


def test_prints_counts_for_a_preset(capsys):
    main(["--preset", "smoke", "--method", "am"])
    out = capsys.readouterr().out
    assert "head.attention" in out and "unet" in out and "total" in out


def test_help_lists_the_options(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    assert "--preset" in capsys.readouterr().out
