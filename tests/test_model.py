"""psvh/model.py: PSVHModel.coarse hands its nets the image in their weights' layout once, which changes no value."""

from __future__ import annotations

import torch

from psvh.bench import build_model, fake_batch


def test_coarse_reorders_the_image_once_and_changes_no_value() -> None:
    torch.manual_seed(0)
    model = build_model("cpu", torch.device("cpu"), channels_last=True).train()
    image = fake_batch(torch.device("cpu"), batch=3)["image"]  # NCHW, as the loader gives it

    def grads(outputs):
        model.zero_grad(set_to_none=True)
        sum(o.double().square().sum() for o in outputs).backward()
        return [p.grad.clone() for p in model.parameters() if p.grad is not None]

    out = model.coarse(image, vnet_images=2)
    got = [out["coarse_logits"], out["silhouette_logits"], out["pose"]]
    # the reference: each net on the NCHW image itself (each conv then reorders it on its own)
    pose, _ = model.pnet.forward_with_logits(image, None)
    ref = [model.vnet(image[:2]), model.snet(image), pose]
    for a, b in zip(got, ref):
        assert torch.equal(a, b)
    got_grads = grads(got)
    ref_grads = grads([model.vnet(image[:2]), model.snet(image), model.pnet.forward_with_logits(image, None)[0]])
    assert len(got_grads) == len(ref_grads) > 0
    for a, b in zip(got_grads, ref_grads):
        assert torch.equal(a, b)
