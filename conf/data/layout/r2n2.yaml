# What every data config shares: a tree in the 3D-R2N2 layout (ROOT/ShapeNetRendering, ROOT/ShapeNetVox32)
# read by R2N2DataModule. `data=synthetic` and `data=r2n2` extend it; `root` has no default here (`???`).
_target_: psvh.data.datamodule.R2N2DataModule
root: ???               # the folder holding ShapeNetRendering/ and ShapeNetVox32/
categories: [car, airplane, chair, couch]
# Extra categories for your own trees (python -m psvh.data.prepare): name -> synset folder under
# ShapeNetRendering/ and ShapeNetVox32/, merged over the built-in R2N2 table (airplane: "02691156", ...).
# Quote the id so leading zeros survive. e.g. data.synsets='{mycups: "93469159"}' data.categories=[mycups]
synsets: null
generate:               # the generator's settings (psvh.data.generate), used where the tree is generated
  models_per_category: 100
  seed: ${seed}
  workers: 2
  # 1: flat colours, one light (the default, until version 2's effect on Table 1 and sim-to-real is measured);
  # 2: ShapeNet-like materials (paint, wood, fabric, chrome, glass, ...), textures, specular highlights, three
  # lights, smooth normals (psvh.data.materials); its tree is synthetic-v2-n<N>-seed<S>. data.generate.version=2
  version: 1
  # null: the version's own shapes (2: psvh.data.grammar's families); v1: version 1's shapes under version 2's
  # appearance (tree synthetic-v2-v1shapes-...), to measure appearance and shapes as separate levers
  shapes: null
batch_size: ${training.batch_size}   # one optimiser step, all ranks together (training=paper: 24)
eval_batch_size: 64
# auto: 0 (in-process; items are cheap slices of the cache) on machines with <= 4 CPU cores such as a 2-core
# laptop; else (cores / local ranks) - 1, capped at 8. An int overrides it. Memory is pinned on CUDA.
num_workers: auto
image_size: 128
crop_shift: 0           # > 0: random crop shift in training (pixels), updates t_u, t_v
crop_scale: 0.0         # > 0: random crop zoom in training, log-uniform in [1/(1+x), 1+x], updates t_u, t_v, t_Z
background_prob: 0.5    # paper: half of the training images on natural-image crops
backgrounds_dir: null   # null = photos bundled with scikit-image; or a folder (e.g. SUN397)
test_background: clean  # clean | images (paper Table 2)
test_split: test        # test | val | all
splits: protocol        # protocol: 3D-R2N2 split (or ROOT/split.json) | all: every model in train, val and
                        # test (one model per category samples); warns: such results are not held out
split_file: null        # a Pix2Vox ShapeNet.json to split by; null = ROOT/ShapeNet.json if any (ROOT/split.json wins)
cache_dir: ${paths.cache_dir}  # memory-mapped rendering cache (CACHE_DIR/views/<key>), built once by rank 0
                               # and shared by all ranks; null = decode into memory in every process
views: null
max_models_per_category: null
on_bad_file: error      # error: stop before training listing every bad path; skip: leave out and count
seed: ${seed}
