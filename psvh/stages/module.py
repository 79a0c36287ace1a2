"""The shared LightningModule: a :class:`psvh.model.PSVHModel` plus its evaluation and logging.

Stages (:mod:`psvh.stages.coarse`, ``refine``, ``finetune``) subclass it and only define what trains, the
loss and the optimiser; evaluation (``test_step``, :class:`psvh.evaluation.Evaluator`) is the same for every
stage, so any stage's checkpoint can be evaluated (``+stage=eval``).
"""

from __future__ import annotations

from collections.abc import Sequence

import lightning as L
import torch
from torch import Tensor

from psvh.config import HullSource
from psvh.evaluation.evaluator import PER_SAMPLE_COLUMNS, Evaluator, probabilities
from psvh.evaluation.metrics import DEFAULT_VOXEL_THRESHOLDS
from psvh.geometry import pose_to_rt
from psvh.model import PSVHModel


class ReconstructionModule(L.LightningModule):
    """Evaluates (and, in subclasses, trains) a :class:`psvh.model.PSVHModel`.

    Args:
        model: the whole model (:func:`psvh.model.build_model`).
        categories: category names, in the order of the data's category ids.
        test_hull: hull used at validation/test: ``predicted`` (S-Net + P-Net), ``gt`` or ``none``.
        thresholds: IoU and F-score thresholds reported (0.4 is the paper's).
        fscore: measure F-score@1 % in the test epoch (never in validation: :class:`psvh.evaluation.Evaluator`).
        refine: evaluate V⁺ (R-Net); False evaluates V-, S- and P-Net only (a coarse checkpoint).
        run_config: the resolved config stored in every checkpoint (:meth:`on_save_checkpoint`).
        stage_key: the stage's config key (:func:`psvh.pipeline.stage_key`), stored beside it.
        stage_name: the stage (``conf/stage/<name>.yaml``) this module trains, stored in its checkpoints;
            None: the class's own (a stage file may reuse another stage's class).
    """

    stage_name = "eval"

    def __init__(self, model: PSVHModel, categories: Sequence[str], test_hull: HullSource = "predicted",
                 thresholds: Sequence[float] = DEFAULT_VOXEL_THRESHOLDS, refine: bool = True,
                 run_config: dict | None = None, stage_key: str | None = None, stage_name: str | None = None,
                 fscore: bool = True):
        super().__init__()
        if stage_name is not None:
            self.stage_name = stage_name
        self.model = model
        self.categories = list(categories)
        self.test_hull = test_hull
        if model.rnet_channels > 1 and test_hull == "none":
            raise ValueError("test_hull='none' needs an R-Net with 1 input map (ablation=no_hull)")
        self.refine_at_test = refine
        self.run_config, self.stage_key = run_config, stage_key
        self.evaluator = Evaluator(self.categories, thresholds, fscore=fscore)
        self._per_sample_rows: list[dict[str, Tensor]] = []
        self.per_sample: dict[str, Tensor] | None = None  # set at the end of each test epoch
        self.results: dict | None = None  # set at the end of each test epoch (see on_test_epoch_end)

    def predict_all(self, batch: dict, hull_source: HullSource, refine: bool = True) -> dict[str, Tensor]:
        """The model on a data-module batch (GT silhouette and pose feed a ``gt`` hull)."""
        return self.model(batch["image"], batch["K"], batch.get("category"), hull=hull_source, refine=refine,
                          silhouette_gt=batch.get("silhouette"), pose_gt=batch.get("pose"))

    # ----------------------------------------------------------------------------- evaluation
    def _evaluate_batch(self, batch: dict, fscore: bool) -> dict[str, Tensor]:
        probs = probabilities(self.predict_all(batch, self.test_hull, refine=self.refine_at_test))
        self.evaluator.update(probs, batch, fscore=fscore)
        return probs

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        self._evaluate_batch(batch, fscore=False)  # F-score (CPU-bound) is for the test epoch only

    def on_validation_epoch_end(self) -> None:
        self.log_dict(self.evaluator.summary(prefix="val/"), sync_dist=False)
        self.evaluator.reset()

    def on_test_epoch_start(self) -> None:
        self.evaluator.reset()
        self._per_sample_rows, self.per_sample, self.results = [], None, None

    def test_step(self, batch: dict, batch_idx: int) -> None:
        self._per_sample_rows.append(self.evaluator.per_sample(self._evaluate_batch(batch, fscore=True), batch))

    def on_test_epoch_end(self) -> None:
        """Results are computed here, inside the test epoch: under DDP the metric states are still on this
        rank's device and the process group still lives (after ``trainer.test`` returns, Lightning's teardown
        has moved the states to the CPU, which NCCL cannot sync)."""
        self.per_sample = self._gather_per_sample()
        self.results = self.evaluator.results()

    def _gather_per_sample(self) -> dict[str, Tensor]:
        """Every test image's row once, rank-major. Evaluation shards are unpadded (the data module's
        sampler), so they may differ in length by one: each rank pads to the longest and the padding is cut."""
        local = {k: (torch.cat([r[k] for r in self._per_sample_rows]) if self._per_sample_rows
                     else torch.zeros(0, dtype=dtype)) for k, dtype in PER_SAMPLE_COLUMNS.items()}
        if self.trainer.world_size == 1:
            return local
        count = torch.tensor(len(local["view"]), device=self.device)
        counts = self.all_gather(count).reshape(-1)  # (world,)
        longest = int(counts.max())
        padded = {k: torch.cat([v, v.new_zeros(longest - len(v))]).to(self.device) for k, v in local.items()}
        gathered = self.all_gather(padded)  # (world, longest) each
        keep = (torch.arange(longest, device=self.device)[None] < counts[:, None]).reshape(-1)
        return {k: v.reshape(-1)[keep].cpu() for k, v in gathered.items()}

    # ----------------------------------------------------------------------------- visualisation
    @torch.no_grad()
    def visualize(self, batch: dict) -> dict:
        """Numpy views of a few samples for the Rerun callback (see :class:`psvh.callbacks.RerunLogger`)."""
        out = self.predict_all(batch, self.test_hull, refine=self.refine_at_test)
        R, t = pose_to_rt(out["pose"].float(), batch["K"])
        R_gt, t_gt = pose_to_rt(batch["pose"], batch["K"])
        vis = {"image": batch["image"].permute(0, 2, 3, 1), "silhouette_gt": batch["silhouette"][:, 0],
               "silhouette_pred": torch.sigmoid(out["silhouette_logits"].float())[:, 0], "K": batch["K"],
               "R": R, "t": t, "R_gt": R_gt, "t_gt": t_gt, "voxels_gt": batch["voxels"][:, 0],
               "coarse": torch.sigmoid(out["coarse_logits"].float())[:, 0], "category": batch["category"]}
        if "hull" in out:
            vis["hull"] = out["hull"][:, 0]
        if "refined_logits" in out:
            vis["refined"] = torch.sigmoid(out["refined_logits"].float())[:, 0]
        vis = {k: v.detach().float().cpu().numpy() for k, v in vis.items()}
        vis["category"] = vis["category"].astype(int)
        vis["name"] = [f"{self.categories[int(c)]}_{int(m)}_{int(v)}" for c, m, v in
                       zip(batch["category"], batch["model_index"], batch["view"])]
        return vis

    # ----------------------------------------------------------------------------- checkpoints
    def on_save_checkpoint(self, checkpoint: dict) -> None:
        """Every checkpoint carries the resolved config that produced it and its stage."""
        checkpoint["psvh"] = {"stage": self.stage_name, "key": self.stage_key, "config": self.run_config}

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        """Resuming a ``last.ckpt`` written before the nets were one :class:`PSVHModel` (keys ``vnet.…``, now
        ``model.vnet.…``): its keys are renamed, so an interrupted stage resumes across the upgrade."""
        state = checkpoint.get("state_dict", {})
        if state and not any(k.startswith("model.") for k in state):
            checkpoint["state_dict"] = {f"model.{k}": v for k, v in state.items()}

    def configure_optimizers(self):  # the eval stage never trains
        return None
