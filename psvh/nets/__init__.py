"""The four PSVH sub-networks (SPEC §2). All return logits; the caller applies the sigmoid.

Each class takes width/depth kwargs; the ``paper`` and ``cpu`` presets (``conf/model/*.yaml``) are the same
classes with different arguments. ``python -m psvh.nets.summary`` prints their sizes and FLOPs.
"""

from psvh.nets.encoder import EncoderOutput, ImageEncoder
from psvh.nets.pnet import PNet
from psvh.nets.rnet import RNet
from psvh.nets.snet import SNet
from psvh.nets.vnet import VNet, VoxelDecoder

__all__ = ["EncoderOutput", "ImageEncoder", "PNet", "RNet", "SNet", "VNet", "VoxelDecoder"]
