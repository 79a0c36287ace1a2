# Training-image augmentation (psvh.data.augment.ImageAugment): applied to the train split only, to the
# composited RGB image after the background blend; silhouettes, voxels and poses are untouched, val / test
# items never augmented. Every op is off here (the default): training items, and the stage keys, are exactly
# those without augmentation. `data/augment=sim_to_real` (or experiment=augment) turns a set on; any field
# can be set alone, e.g. data.augment.noise_std=0.03. Parameters are drawn per item and epoch from the
# loader's per-item generator (seed, epoch, item), in this order: brightness, contrast, saturation, hue,
# gamma, blur, noise, JPEG.
_target_: psvh.data.augment.ImageAugment
brightness: 0.0         # b: every channel x a factor from U[max(0, 1-b), 1+b] (torchvision ColorJitter's)
contrast: 0.0           # c: blend towards the image's mean grey, factor from U[max(0, 1-c), 1+c]
saturation: 0.0         # s: blend each pixel towards its grey, factor from U[max(0, 1-s), 1+s]
hue: 0.0                # h <= 0.5: rotate colours about the grey axis by U[-h, h] turns
gamma: 0.0              # g: x ** gamma, gamma log-uniform in [e^-g, e^g] (0.3: [0.74, 1.35]); exposure
blur_prob: 0.0          # probability of a Gaussian blur (defocus, motion, resampling)
blur_sigma: [0.4, 1.2]  # its sigma in pixels, uniform in [min, max]
noise_std: 0.0          # additive Gaussian sensor noise; each image draws its std from U[0, noise_std] ([0, 1] units)
jpeg_prob: 0.0          # probability of a JPEG round trip (in memory, Pillow)
jpeg_quality: [40, 90]  # its quality, uniform integer in [min, max] (1-95)
procedural_backgrounds: 0.0  # share of the background-blended training images (data.background_prob) whose
                             # background is procedural (gradients, value noise, stripes/checkers, clutter;
                             # psvh.data.backgrounds) instead of a training-pool photo; val/test: held-out photos
plain_backgrounds: 0.0       # share of the background-blended training images on one plain colour (half random,
                             # half light grey; psvh.data.backgrounds.plain_background), drawn before the above
object_recolour: 0.0         # probability that the object's colours become a neutral material before the blend
                             # (greys and whites; psvh.data.augment.recolour_object): no colour means background
