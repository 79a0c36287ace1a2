"""Evaluation: per-category voxel IoU, silhouette IoU and pose error (paper Tables 1–3)."""

from psvh.evaluation.metrics import (
    PoseError,
    SilhouetteIoU,
    VoxelIoU,
    per_sample_iou,
    per_sample_voxel_iou,
    pose_errors,
)

__all__ = ["VoxelIoU", "SilhouetteIoU", "PoseError", "per_sample_iou", "per_sample_voxel_iou", "pose_errors"]
