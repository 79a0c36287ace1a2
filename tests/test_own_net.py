"""A user's own net plugs in as one class plus one YAML file under ``conf/model/<net>/``: here a tiny R-Net
replacement, in a config folder of the user's own (``hydra.searchpath``, so the repository is untouched), goes
through the same chain, evaluation and metrics.json as the built-in one."""

from __future__ import annotations

import json
from pathlib import Path

import torch
from torch import Tensor, nn

from psvh.model import PSVHModel
from psvh.pipeline import run_pipeline, stage_key

CHAIN = ("coarse", "refine", "finetune")


class TinyRNet(nn.Module):
    """The R-Net contract: ``in_channels`` (the ablation's 1, 2 or 4 maps) and
    ``forward(maps (B, C, 32, 32, 32) probabilities, coarse_logits (B, 1, 32, 32, 32)) → V⁺ logits
    (B, 1, 32, 32, 32)``. Here: V's logits plus one 3×3×3 convolution of the maps."""

    def __init__(self, in_channels: int, width: int = 4):
        super().__init__()
        self.in_channels = in_channels
        self.conv = nn.Sequential(nn.Conv3d(in_channels, width, 3, padding=1), nn.ReLU(),
                                  nn.Conv3d(width, 1, 3, padding=1))

    def forward(self, maps: Tensor, coarse_logits: Tensor) -> Tensor:
        return coarse_logits + self.conv(maps)


TINY_RNET_YAML = f"""\
# A user's R-Net: its class and its arguments (in_channels follows the ablation, as the built-in one's)
_target_: {__name__}.TinyRNet
in_channels: ${{ablation.rnet_inputs}}
width: 4
"""


def test_an_own_rnet_is_one_class_and_one_yaml_and_runs_the_whole_chain(compose_psvh, tiny_overrides, tmp_path):
    own_conf = tmp_path / "my_conf"
    (own_conf / "model" / "rnet").mkdir(parents=True)
    (own_conf / "model" / "rnet" / "tiny.yaml").write_text(TINY_RNET_YAML)
    root = tmp_path / "out"

    def compose(*extra: str):
        return compose_psvh(*tiny_overrides, "+stage=finetune", *extra, output_root=root, output_dir=root / "run")

    cfg = compose(f"hydra.searchpath=[file://{own_conf}]", "model/rnet=tiny")
    builtin = compose()
    assert cfg.model.rnet == {"_target_": f"{__name__}.TinyRNet", "in_channels": 4, "width": 4}
    assert cfg.model.vnet == builtin.model.vnet  # the rest of the preset is untouched
    # coarse (V, S, P) is shared with the built-in model's chain; the stages with an R-Net are keyed anew
    assert stage_key(cfg, "coarse") == stage_key(builtin, "coarse")
    assert all(stage_key(cfg, s) != stage_key(builtin, s) for s in ("refine", "finetune"))

    metrics = run_pipeline(cfg)
    assert set(metrics["checkpoints"]) == set(CHAIN)
    ckpt = torch.load(metrics["checkpoints"]["finetune"], map_location="cpu", weights_only=False)
    assert any(k.startswith("model.rnet.conv.") for k in ckpt["state_dict"])
    written = json.loads((Path(cfg.paths.output_dir) / "metrics.json").read_text())
    after = written["test"]["iou_after"]["0.4"]
    assert set(after["per_category"]) == {"car", "chair"} and 0.0 <= after["mean"] <= 1.0

    from psvh.model import load_model

    model, stored, stage = load_model(metrics["checkpoints"]["finetune"])  # rebuilt from its own stored config
    assert isinstance(model, PSVHModel) and isinstance(model.rnet, TinyRNet) and stage == "finetune"
    assert torch.equal(model.rnet.conv[0].weight, ckpt["state_dict"]["model.rnet.conv.0.weight"])
