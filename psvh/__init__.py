"""psvh: single-view 3D reconstruction with a probabilistic single-view visual hull (Wang et al., AAAI 2019).

Layout follows the method: ``psvh.data`` (R2N2 reading, generation) → ``psvh.nets`` (V/S/P/R-Net)
→ ``psvh.hull`` (PSVH layer) → ``psvh.stages`` (LightningModules) → ``psvh.evaluation``.
Conventions (frames, units, voxel axes) are stated once, in :mod:`psvh.geometry`.
"""

__version__ = "0.1.0"

from psvh.config import register as _register_schemas
from psvh.data.version import register_resolvers as _register_data_resolvers
from psvh.precision import register_resolvers as _register_resolvers

_register_resolvers()  # the psvh_precision resolver the trainer configs use
_register_data_resolvers()  # psvh_generator_tag: the generator version in conf/data/synthetic.yaml's root
_register_schemas()  # conf/'s structured-config schemas (psvh.config), named by the YAML files' defaults
