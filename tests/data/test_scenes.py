"""``psvh.data.scenes``: the object locator's training pairs hold the object where the target says, through the
windows the crop looks through."""

from __future__ import annotations

import numpy as np
import pytest

from psvh.data import scenes
from psvh.data.scenes import LocatorScenes, locator_sample, object_box, paste_sprite
from psvh.data.r2n2 import R2N2_FILL

RED = (250, 20, 20)


def red_view(x0=40, y0=30, x1=90, y1=110) -> np.ndarray:
    """A 137² RGBA rendering of an opaque red box."""
    rgba = np.zeros((137, 137, 4), np.uint8)
    rgba[y0:y1, x0:x1] = (*RED, 255)
    return rgba


def is_red(image: np.ndarray) -> np.ndarray:
    return (image[..., 0] > 200) & (image[..., 1] < 80) & (image[..., 2] < 80)


def test_object_box_by_hand():
    alpha = np.zeros((10, 20), np.uint8)
    alpha[2:5, 3:9] = 200
    alpha[7, 15] = 100                                              # below the threshold: not the object
    assert object_box(alpha) == [3, 2, 9, 5]
    assert object_box(np.zeros((4, 4), np.uint8)) is None


@pytest.mark.parametrize("fx,fy", [(0.0, 0.0), (1.0, 1.0), (0.25, 0.75)])
def test_paste_sprite_puts_the_scaled_object_where_its_fractions_say(fx, fy):
    background = np.full((300, 400, 3), 60, np.uint8)
    photo, mask = paste_sprite(red_view(), background, 2.0, fx, fy)  # 50 × 80 → 100 × 160
    x, y = round(fx * (400 - 100)), round(fy * (300 - 160))
    assert object_box(mask.astype(np.uint8) * 255) == [x, y, x + 100, y + 160]
    np.testing.assert_array_equal(is_red(photo), mask)
    assert (photo[~mask] == 60).all()


@pytest.mark.parametrize("distractors", [0.0, 1.0])
@pytest.mark.parametrize("second_look", [0.0, 1.0])
def test_locator_sample_target_is_the_object_and_the_object_is_inside(monkeypatch, distractors, second_look):
    """Through either window, with or without distractors (they lie under the object, so it stays whole, and are
    not in the target): the target is the red object; the second look frames it at about R2N2's scale."""
    monkeypatch.setattr(scenes, "DISTRACTORS", distractors)
    monkeypatch.setattr(scenes, "SECOND_LOOK", second_look)
    backgrounds = [np.full((200, 260, 3), (20, 60, 200), np.uint8)]   # blue photos: the object is the red
    rng = np.random.default_rng(0)
    for _ in range(20):
        image, target = locator_sample(red_view(), backgrounds, rng)
        assert image.shape == (128, 128, 3) and target.shape == (128, 128) and set(np.unique(target)) <= {0.0, 1.0}
        red = is_red(image)
        assert (red & (target == 0)).sum() <= 0.1 * max(1, target.sum())  # resampling edges only
        assert (target == 1).sum() > 0 and (red[target == 1]).mean() > 0.8
        ys, xs = np.nonzero(target)
        longer = max(xs.max() - xs.min() + 1, ys.max() - ys.min() + 1)
        if second_look:
            jitter = np.exp(scenes.SECOND_LOOK_JITTER)
            assert R2N2_FILL * 128 / jitter - 3 <= longer <= R2N2_FILL * 128 * jitter + 3
        else:   # the whole frame in the square: the object's side is a fill of the frame's shorter side
            assert 128 * scenes.ASPECTS[0] * scenes.OBJECT_FILLS[0] - 3 <= longer <= 128 * scenes.OBJECT_FILLS[1] + 3


def test_scenes_are_deterministic_per_seed_and_skip_empty_views():
    views = np.stack([np.stack([red_view(), np.zeros((137, 137, 4), np.uint8)])] * 3)   # (3, 2, 137, 137, 4)
    backgrounds = [np.full((150, 150, 3), 90, np.uint8)]
    a, b, c = (iter(LocatorScenes(views, backgrounds, seed=s)) for s in (1, 1, 2))
    first = [next(a) for _ in range(6)]
    again = [next(b) for _ in range(6)]
    other = next(c)
    for x, y in zip(first, again):
        assert x["image"].shape == (3, 128, 128) and x["mask"].shape == (1, 128, 128)
        assert x["image"].equal(y["image"]) and x["mask"].equal(y["mask"])
        assert x["mask"].sum() > 0                                    # an empty rendering never comes out
    assert not other["image"].equal(first[0]["image"])
    with pytest.raises(ValueError, match="RGBA"):
        LocatorScenes(views[..., :3], backgrounds)


def test_distractor_is_one_compact_patch_of_about_the_given_side():
    green = [np.full((90, 120, 3), (20, 200, 40), np.uint8)]
    side, painted = 40, 0
    for seed in range(30):
        canvas = np.ones((128, 128, 3), np.float32)
        scenes.add_distractor(canvas, green, np.random.default_rng(seed), side)
        changed = (canvas < 0.999).any(axis=2)
        if not changed.any():
            continue
        painted += 1
        ys, xs = np.nonzero(changed)
        longest = side * scenes.DISTRACTOR_SIDES[1] * np.sqrt(1.6) + 2       # the largest side at the widest aspect
        assert xs.max() - xs.min() < longest and ys.max() - ys.min() < longest
        again = np.ones((128, 128, 3), np.float32)
        scenes.add_distractor(again, green, np.random.default_rng(seed), side)
        np.testing.assert_array_equal(again, canvas)                           # a function of the rng's state
    assert painted >= 20                                                       # most land at least partly inside
    for seed in range(40):                                                     # a tiny object's: 2–6 px
        scenes.add_distractor(np.ones((128, 128, 3), np.float32), green, np.random.default_rng(seed), 4)


def test_recoloured_scenes_have_a_neutral_object_and_recolour_0_keeps_the_stream():
    """``recolour=1``: every scene's object (where the target is 1) is a neutral grey or white, where without
    recolouring it is the view's red; ``recolour=0`` draws nothing extra (the same stream as before)."""
    views = np.stack([np.stack([red_view()])] * 2)                      # (2, 1, 137, 137, 4)
    backgrounds = [np.full((150, 150, 3), 90, np.uint8)]
    plain = iter(LocatorScenes(views, backgrounds, seed=3))
    zero, grey = (iter(LocatorScenes(views, backgrounds, seed=3, recolour=r)) for r in (0.0, 1.0))
    for _ in range(4):
        p, z, g = next(plain), next(zero), next(grey)
        assert p["image"].equal(z["image"]) and p["mask"].equal(z["mask"])
        for scene, red in ((p, True), (g, False)):
            inside = (scene["mask"][0] > 0.99).numpy()
            rgb = scene["image"].numpy().transpose(1, 2, 0)[inside] * 255.0   # (n, 3) the object's pixels
            assert inside.sum() > 50
            saturation = np.median(rgb.max(axis=1) - rgb.min(axis=1))
            # recoloured: at most half the red's spread (230) kept, plus the ±8 % tint of a grey ≤ 255: < 136
            assert (saturation > 200) if red else (saturation < 0.5 * (250 - 20) + 0.16 * 255 * 0.5), saturation
    with pytest.raises(ValueError, match="recolour"):
        LocatorScenes(views, backgrounds, recolour=1.5)
