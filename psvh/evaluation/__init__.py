"""Evaluation: per-category voxel IoU, F-score@1 %, silhouette IoU and pose error (paper Tables 1–3)."""

from psvh.evaluation.fscore import VoxelFScore, fscore_per_sample, surface_points
from psvh.evaluation.metrics import (
    PoseError,
    SilhouetteIoU,
    VoxelIoU,
    per_sample_iou,
    per_sample_voxel_iou,
    pose_errors,
)

__all__ = ["VoxelIoU", "VoxelFScore", "SilhouetteIoU", "PoseError", "per_sample_iou", "per_sample_voxel_iou",
           "pose_errors", "fscore_per_sample", "surface_points"]
