# A real 3D-R2N2 download (or any tree in its layout): ROOT/ShapeNetRendering and ROOT/ShapeNetVox32.
# Run `python -m psvh.data.doctor ROOT` on it first.
defaults:
  - synthetic
  - _self_
root: null              # required: data.root=/path/to/R2N2
generate:
  enabled: false        # a real tree is read, never generated (experiments may still size `generate`)
