"""Tests of psvh/nets/blocks: the 3-D space-to-depth / pixel-shuffle pair, the shared 3-D decoder options and
head, and the subvoxel 3D nets built on them."""

from __future__ import annotations

import pytest
import torch

from psvh.nets import RNet, VNet
from psvh.nets.blocks import (DECODER_3D_DEFAULTS, decoder_3d_head, decoder_3d_options, depth_to_space_3d,
                              space_to_depth_3d, subvoxel_factor)


def test_space_to_depth_channel_order_by_hand() -> None:
    x = torch.arange(2 * 3 * 4 * 6 * 8, dtype=torch.float32).reshape(2, 3, 4, 6, 8)
    y = space_to_depth_3d(x)
    assert y.shape == (2, 24, 2, 3, 4)
    # voxel (2i + a, 2j + b, 2k + c) of channel ch is channel ch·8 + (a·2 + b)·2 + c of cell (i, j, k)
    for ch, a, b, c, i, j, k in [(0, 0, 0, 0, 0, 0, 0), (1, 1, 0, 1, 1, 2, 3), (2, 0, 1, 1, 1, 0, 2)]:
        assert y[1, ch * 8 + (a * 2 + b) * 2 + c, i, j, k] == x[1, ch, 2 * i + a, 2 * j + b, 2 * k + c]


def test_depth_to_space_inverts_space_to_depth() -> None:
    x = torch.randn(2, 5, 8, 4, 6)
    assert torch.equal(depth_to_space_3d(space_to_depth_3d(x)), x)
    y = torch.randn(1, 16, 3, 3, 3)
    assert torch.equal(space_to_depth_3d(depth_to_space_3d(y)), y)


def test_shuffles_are_exact_in_either_layout() -> None:
    """Layouts are a speed matter only: depth-to-space reads a channels-last-3d input (a conv's output under
    channels_last_ weights) through a view and gives the same values as from NCDHW. Space-to-depth checked
    against a plain loop over the hand-checked channel order above, gradients too."""
    x = torch.randn(2, 3, 4, 6, 8, requires_grad=True)
    y = space_to_depth_3d(x)
    # each value by the channel order of test_space_to_depth_channel_order_by_hand, from a plain loop
    ref = torch.empty(2, 24, 2, 3, 4)
    for ch in range(3):
        for a in range(2):
            for b in range(2):
                for c in range(2):
                    ref[:, ch * 8 + (a * 2 + b) * 2 + c] = x.detach()[:, ch, a::2, b::2, c::2]
    assert torch.equal(y, ref)
    w = torch.randn(y.shape)
    (y * w).sum().backward()  # the gradient of a linear map is its transpose: depth-to-space of w
    assert torch.equal(x.grad, depth_to_space_3d(w))
    z = torch.randn(2, 16, 3, 2, 4)
    z_last = z.contiguous(memory_format=torch.channels_last_3d)
    assert torch.equal(depth_to_space_3d(z_last), depth_to_space_3d(z))
    assert torch.equal(space_to_depth_3d(depth_to_space_3d(z_last)), z)


def test_space_to_depth_rejects_odd_sizes() -> None:
    with pytest.raises(ValueError, match="not divisible by 2"):
        space_to_depth_3d(torch.zeros(1, 1, 4, 5, 4))
    with pytest.raises(ValueError, match="not a multiple of 2³"):
        depth_to_space_3d(torch.zeros(1, 12, 2, 2, 2))


def test_subvoxel_vnet_puts_each_cell_logit_on_its_own_voxel() -> None:
    net = VNet(encoder=dict(stem_channels=8, stem_kernel=5, stem_stride=2, stem_convs=0, linear_stem_and_plain=False,
                            stage_channels=[8, 8, 8, 8, 8], stage_kinds=["none"] * 5, block_convs=1),
               feature_dim=16, decoder_channels=[8, 8, 8], block_convs=[0, 0], head_channels=0, subvoxel=True)
    with torch.no_grad():
        net.decoder.out.weight.zero_()
        net.decoder.out.bias.copy_(torch.arange(8.0))
        logits = net(torch.rand(1, 3, 128, 128))
    assert logits.shape == (1, 1, 32, 32, 32)
    for a in range(2):
        for b in range(2):
            for c in range(2):
                assert torch.all(logits[0, 0, a::2, b::2, c::2] == (a * 2 + b) * 2 + c)


def test_subvoxel_4_vnet_puts_each_of_64_cell_logits_on_its_own_voxel() -> None:
    net = VNet(encoder=dict(stem_channels=8, stem_kernel=5, stem_stride=2, stem_convs=0, linear_stem_and_plain=False,
                            stage_channels=[8, 8, 8, 8, 8], stage_kinds=["none"] * 5, block_convs=1),
               feature_dim=16, decoder_channels=[8, 8], block_convs=[0], head_channels=0, subvoxel=4)
    assert net.decoder.out.out_channels == 64 and len(net.decoder.ups) == 1
    with torch.no_grad():
        net.decoder.out.weight.zero_()
        net.decoder.out.bias.copy_(torch.arange(64.0))
        logits = net(torch.rand(1, 3, 128, 128))
    assert logits.shape == (1, 1, 32, 32, 32)
    for a, b, c in [(0, 0, 0), (3, 0, 1), (1, 2, 3), (3, 3, 3)]:  # offset inside the 4³ block → channel (a·4 + b)·4 + c
        assert torch.all(logits[0, 0, a::4, b::4, c::4] == (a * 4 + b) * 4 + c)
    with pytest.raises(ValueError, match="channels needs 2 entries"):
        VNet(decoder_channels=[8, 8, 8], block_convs=[0], subvoxel=4)


@pytest.mark.parametrize("value, factor", [(False, 1), (True, 2), (1, 1), (2, 2), (4, 4)])
def test_subvoxel_factor_reads_bools_and_block_edges(value, factor) -> None:
    assert subvoxel_factor(value, "test") == factor


def test_subvoxel_factor_rejects_other_edges_naming_the_net() -> None:
    with pytest.raises(ValueError, match=r"VoxelDecoder: subvoxel=3"):
        VNet(subvoxel=3)
    with pytest.raises(ValueError, match=r"RNet: subvoxel=4; use false, true \(= 2\) or one of \[1, 2\]"):
        RNet(subvoxel=4)


def test_subvoxel_rnet_sees_every_voxel_of_its_maps() -> None:
    torch.manual_seed(0)
    net = RNet(in_channels=2, channels=[8, 8, 8], first_kernel=3, bottleneck_channels=8, block_convs=[0, 0],
               head_channels=0, subvoxel=True)
    maps, coarse = torch.rand(1, 2, 32, 32, 32), torch.zeros(1, 1, 32, 32, 32)
    with torch.no_grad():
        base = net(maps, coarse)
        for voxel in [(0, 0, 0), (5, 6, 7), (31, 30, 1)]:  # each parity inside its 2³ cell
            moved = maps.clone()
            moved[0, 1][voxel] += 1.0
            assert (net(moved, coarse) - base).abs()[0, 0][voxel] > 0
    with pytest.raises(ValueError, match="channels needs 3 entries"):
        RNet(channels=[8, 16, 32, 64], subvoxel=True)


def test_decoder_3d_options_fill_paper_defaults_and_reject_unknown_names() -> None:
    assert decoder_3d_options("VNet", {}) == DECODER_3D_DEFAULTS
    assert decoder_3d_options("VNet", {"head_channels": 0})["head_channels"] == 0
    with pytest.raises(TypeError, match=r"RNet got unexpected keyword argument\(s\) \['head_conv'\]"):
        RNet(head_conv=2)
    with pytest.raises(TypeError, match=r"VNet got unexpected keyword argument\(s\) \['subvoxels'\]"):
        VNet(subvoxels=True)


@pytest.mark.parametrize("head_channels, subvoxel, modules", [(16, False, ("UpBlock3d", 16, 1)),
                                                              (0, True, ("Identity", 8, 8))])
def test_decoder_3d_head_builds_head_block_then_logit_conv(head_channels, subvoxel, modules) -> None:
    options = decoder_3d_options("test", {"head_channels": head_channels, "head_convs": 1, "subvoxel": subvoxel})
    head, out = decoder_3d_head(8, options)
    assert (type(head).__name__, out.in_channels, out.out_channels) == modules
    assert out(head(torch.zeros(1, 8, 4, 4, 4))).shape == (1, modules[2], 4, 4, 4)
