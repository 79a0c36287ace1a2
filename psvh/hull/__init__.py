"""The PSVH layer: silhouette + pose → probabilistic visual hull on the unit voxel grid."""

from psvh.hull.visual_hull import VisualHull, sample_silhouette, spatial_gradient, visual_hull

__all__ = ["VisualHull", "visual_hull", "sample_silhouette", "spatial_gradient"]
