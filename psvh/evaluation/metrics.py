"""Evaluation metrics (paper Tables 1–3): voxel IoU, silhouette IoU, pose error, averaged per category.

This module states their conventions once and re-exports them: IoU in :mod:`psvh.evaluation.iou`, pose error in
:mod:`psvh.evaluation.pose`, the input checks and the category mean that every metric (F-score too) shares in
:mod:`psvh.evaluation.common`.

All metrics are :class:`torchmetrics.Metric` subclasses whose states carry a ``dist_reduce_fx``, so ``compute()``
gives the same result under DDP as in one process over all data. ``update`` is batched (no loops over samples).

* **Two means, labelled.** Every metric keeps per-category sums; ``mean`` is the mean of the per-category means
  over the categories that have samples (the paper's "Mean" column, the default everywhere) and ``sample_mean``
  the mean over all samples (Pix2Vox's "overall"). They coincide only on a balanced split. A category with no
  samples reads NaN and is left out of ``mean``. :class:`PoseError` names them ``<error>_category_mean_<unit>``
  and ``<error>_sample_mean_<unit>`` (e.g. ``rotation_category_mean_deg``).
* **IoU** of one sample at threshold ``t``: ``|{p ≥ t} ∧ gt| / |{p ≥ t} ∨ gt|``, with IoU = 1 when prediction
  and ground truth are both empty. 3D-R2N2 and the paper use ``p ≥ 0.4`` for voxels (SPEC §5–§6).
* **Pose error** (Table 3): rotation error = geodesic angle (degrees) between R(pred) and R(gt); translation
  error = ‖t_pred − t_gt‖ / ‖t_gt‖ · 100 (percent), with ``(R, t)`` from :func:`psvh.geometry.pose_to_rt`
  (pose layout and frames are defined in :mod:`psvh.geometry`). Both are computed in float64.

``compute()`` returns plain dicts of tensors; callers that log scalars pick entries (e.g. ``out["mean"][i]``).
torchmetrics squeezes every 1-element tensor of a ``compute()`` result to 0-d, so with one category or one
threshold the ``(C,)``/``(T,)`` entries come back as 0-d tensors.
"""


from psvh.evaluation.common import check_categories_and_thresholds
from psvh.evaluation.iou import (
    DEFAULT_VOXEL_THRESHOLDS,
    R2N2_VOXEL_THRESHOLD,
    SilhouetteIoU,
    VoxelIoU,
    per_sample_iou,
    per_sample_voxel_iou,
)
from psvh.evaluation.pose import PoseError, pose_errors

__all__ = ["R2N2_VOXEL_THRESHOLD", "DEFAULT_VOXEL_THRESHOLDS", "VoxelIoU", "SilhouetteIoU", "PoseError",
           "per_sample_iou", "per_sample_voxel_iou", "pose_errors", "check_categories_and_thresholds"]
