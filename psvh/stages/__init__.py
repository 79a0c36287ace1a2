"""Training stages as LightningModules (SPEC §3): coarse → refine (GT hull) → finetune (predicted hull)."""

from psvh.stages.coarse import CoarseStage
from psvh.stages.finetune import FinetuneStage
from psvh.stages.module import ReconstructionModule
from psvh.stages.refine import RefineStage
from psvh.stages.training import TrainingStage

__all__ = ["CoarseStage", "RefineStage", "FinetuneStage", "ReconstructionModule", "TrainingStage"]
