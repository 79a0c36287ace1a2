"""Tests of psvh/nets: shapes of both presets, R-Net residual and checks, P-Net heads, FLOP budget, CLI, configs."""

from __future__ import annotations

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from psvh.nets import PNet, RNet, SNet, VNet
from psvh.nets.summary import CONF_DIR, NETS, load_preset, main, measure_preset



def build(preset: str, key: str, **overrides):
    cfg = load_preset(preset)[key]
    for k, v in overrides.items():
        cfg[k] = v
    return instantiate(cfg)


def images(batch: int) -> torch.Tensor:
    return torch.rand(batch, 3, 128, 128, generator=torch.Generator().manual_seed(batch))


def grids(batch: int, channels: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(channels)
    return torch.rand(batch, channels, 32, 32, 32, generator=g), torch.randn(batch, 1, 32, 32, 32, generator=g)


@pytest.mark.parametrize("preset,batch", [("cpu", 3), ("paper", 1)])
def test_output_shapes(preset: str, batch: int) -> None:
    torch.manual_seed(0)
    x = images(batch)
    with torch.inference_mode():
        assert build(preset, "vnet")(x).shape == (batch, 1, 32, 32, 32)
        assert build(preset, "snet")(x).shape == (batch, 1, 128, 128)
        assert build(preset, "pnet")(x).shape == (batch, 6)
        maps, coarse = grids(batch, 4)
        assert build(preset, "rnet")(maps, coarse).shape == (batch, 1, 32, 32, 32)


def test_default_constructors_are_the_paper_preset() -> None:
    with torch.device("meta"):
        for key, cls in zip(NETS, (VNet, SNet, PNet, RNet)):
            n_default = sum(p.numel() for p in cls().parameters())
            n_yaml = sum(p.numel() for p in build("paper", key).parameters())
            assert n_default == n_yaml, key


@pytest.mark.parametrize("channels", [1, 2, 4])
def test_rnet_input_channels(channels: int) -> None:
    net = build("cpu", "rnet", in_channels=channels)
    maps, coarse = grids(2, channels)
    with torch.inference_mode():
        assert net(maps, coarse).shape == (2, 1, 32, 32, 32)


def test_rnet_residual_returns_coarse_logits_when_last_layer_is_zero() -> None:
    net = build("cpu", "rnet")
    with torch.no_grad():
        net.out.weight.zero_()
        net.out.bias.zero_()
    maps, coarse = grids(2, 4)
    with torch.inference_mode():
        assert torch.equal(net(maps, coarse), coarse)


def test_rnet_rejects_bad_in_channels() -> None:
    with pytest.raises(ValueError, match=r"in_channels must be one of \(1, 2, 4\).*got 3"):
        RNet(in_channels=3)


@pytest.mark.parametrize(
    "maps_shape,coarse_shape,match",
    [
        ((2, 2, 32, 32, 32), (2, 1, 32, 32, 32), r"RNet maps: expected shape B×4×32×32×32, got 2×2×32×32×32"),
        ((2, 4, 16, 16, 16), (2, 1, 16, 16, 16), r"RNet maps: expected shape B×4×32×32×32, got 2×4×16×16×16"),
        ((2, 4, 32, 32, 32), (1, 1, 32, 32, 32), r"RNet coarse_logits: expected shape 2×1×32×32×32, got 1×1"),
    ],
)
def test_rnet_rejects_bad_shapes(maps_shape, coarse_shape, match: str) -> None:
    net = build("cpu", "rnet")
    with pytest.raises(ValueError, match=match):
        net(torch.zeros(maps_shape), torch.zeros(coarse_shape))


@pytest.mark.parametrize("shape", [(2, 1, 128, 128), (2, 3, 64, 64), (3, 128, 128)])
def test_image_nets_reject_bad_image_shape(shape) -> None:
    with pytest.raises(ValueError, match=r"image: expected shape B×3×128×128, got"):
        build("cpu", "vnet")(torch.zeros(shape))


def test_pnet_category_heads_select_different_outputs() -> None:
    torch.manual_seed(0)
    net = build("cpu", "pnet", num_categories=3, head_init_gain=1.0)
    x = images(1).expand(3, -1, -1, -1)
    with torch.inference_mode():
        out = net(x, torch.tensor([0, 1, 2]))
        for k in range(3):  # each row is that category's head, whatever the other rows ask for
            alone = net(x[:1], torch.tensor([k]))
            torch.testing.assert_close(out[k : k + 1], alone)
    assert not torch.allclose(out[0], out[1]) and not torch.allclose(out[1], out[2])


def test_pnet_with_categories_needs_category() -> None:
    net = build("cpu", "pnet", num_categories=2)
    with pytest.raises(ValueError, match=r"2 per-category heads: pass category"):
        net(images(2))
    with pytest.raises(ValueError, match=r"category: expected a long tensor of shape 2"):
        net(images(2), torch.tensor([0.0, 1.0]))


@pytest.mark.parametrize("preset", ["cpu", "paper"])
def test_untrained_pnet_outputs_near_pose_mean(preset: str) -> None:
    torch.manual_seed(0)
    net = build(preset, "pnet")
    with torch.inference_mode():
        pose = net(images(2))
    err = (pose - net.pose_mean).abs() / net.pose_scale
    angles = slice(3, 6) if net.angle_head == "bins" else slice(0, 6)  # untrained bins: any angle
    assert err[:, angles].max() < 0.5, err
    assert ((pose[:, :3] >= 0) & (pose[:, :3] < 1)).all() or net.angle_head == "direct"


def test_pnet_angle_bins_decode_to_the_bin_centre_plus_residual() -> None:
    from psvh.nets import PNet

    net = PNet(encoder=dict(stem_channels=16, stem_stride=2, stem_convs=0, linear_stem_and_plain=False,
                            stage_channels=[16, 16, 16, 16, 16], stage_kinds=["none", "res", "res", "res", "res"],
                            block_convs=1), feature_dim=32, angle_hidden=16, angle_head="bins", angle_bins=8)
    K = 8
    with torch.no_grad():  # make the head output a fixed, peaked set of logits: bin 3, 0 and 7, no residual
        net.angle_out.linear.weight.zero_()
        bias = torch.zeros(3 * K + 3)
        for i, b in enumerate((3, 0, 7)):
            bias[i * K + b] = 50.0
        net.angle_out.linear.bias = torch.nn.Parameter(bias)
        pose, logits = net.forward_with_logits(images(1))
    assert logits.shape == (1, 3, K)
    assert torch.allclose(pose[0, :3], torch.tensor([3.5, 0.5, 7.5]) / K, atol=1e-5)
    with pytest.raises(ValueError, match="angle_head must be"):
        PNet(angle_head="nope")


def test_bf16_autocast_forward_backward_cpu_preset() -> None:
    torch.manual_seed(0)
    x = images(2)
    maps, coarse = grids(2, 4)
    for key in NETS:
        net = build("cpu", key)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = net(maps, coarse) if key == "rnet" else net(x)
            loss = out.float().square().mean()
        loss.backward()
        grads = [p.grad for p in net.parameters()]
        assert all(g is not None and torch.isfinite(g).all() for g in grads), key


def test_cpu_preset_flops_at_most_ten_percent_of_paper() -> None:
    paper, cpu = measure_preset(load_preset("paper")), measure_preset(load_preset("cpu"))
    total_paper = sum(g for _, g in paper.values())
    total_cpu = sum(g for _, g in cpu.values())
    assert total_cpu <= 0.10 * total_paper, (total_cpu, total_paper)
    assert 0.5 < total_cpu < 4.0  # the laptop budget: a few GFLOPs per image


def test_summary_cli_prints_both_presets(capsys: pytest.CaptureFixture[str]) -> None:
    results = main([])
    text = capsys.readouterr().out
    assert "preset paper" in text and "preset cpu" in text and "cpu / paper" in text
    for key in NETS:
        assert key in text
    assert set(results) == {"paper", "cpu"}


@pytest.mark.parametrize("preset", ["paper", "cpu"])
def test_configs_instantiate_through_hydra_compose(preset: str) -> None:
    with initialize_config_dir(config_dir=str(CONF_DIR.parent), version_base=None):
        cfg = compose(config_name=None, overrides=[f"+model={preset}", "+ablation=full"])
    assert cfg.model.preset == preset
    with torch.device("meta"):
        nets = {key: instantiate(cfg.model[key]) for key in NETS}
    assert isinstance(nets["vnet"], VNet) and isinstance(nets["snet"], SNet)
    assert isinstance(nets["pnet"], PNet) and isinstance(nets["rnet"], RNet)
    assert nets["rnet"].in_channels == 4
