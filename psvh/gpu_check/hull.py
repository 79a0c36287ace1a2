"""Check 3 of :mod:`psvh.gpu_check`: the PSVH layer on the device against the CPU (or float32 against float64 on
a CPU), H and its gradients for each sampling, pose gradient and pose, with per-dtype tolerances."""

from __future__ import annotations

import torch

from psvh.gpu_check.runner import Context

HULL_CASES = [("bilinear", "autograd", 1), ("bilinear", "paper", 1), ("nearest", "autograd", 1),
              ("nearest", "paper", 1), ("bilinear", "autograd", 8)]
# max |a − b| ÷ max |reference| allowed, by the lower of the two dtypes. Two lookups are discontinuous, and
# rounding may flip them between devices or dtypes: nearest sampling at a pixel border, and the max over
# sub-voxel samples (spv > 1) at a near-tie, whose gradient then goes to another pixel; there a few elements of H
# and dl/dS (ALLOWED_FLIPS of them; 0.17 % seen for spv 8 in float32 vs float64 on a CPU) may exceed it
HULL_TOL = {torch.float64: {"hull": 1e-9, "grad_silhouette": 1e-9, "grad_pose": 1e-8},
            torch.float32: {"hull": 1e-4, "grad_silhouette": 1e-4, "grad_pose": 2e-3}}
ALLOWED_FLIPS = 5e-3  # fraction of elements, discontinuous cases only; grad_pose then gets 10× its tolerance


def hull_inputs(near: bool) -> dict[str, torch.Tensor]:
    """CPU float64 inputs (B = 2): smooth silhouettes (B, 1, 48, 48), poses (B, 6) with the grid well in front
    of the camera (``near=False``) or partly behind it (``near=True``, the clamped path), K (B, 3, 3), and a
    fixed weight (B, 1, 32, 32, 32) for the loss Σ w·H."""
    from psvh.geometry import intrinsics_matrix

    g = torch.Generator().manual_seed(1)
    centres = torch.arange(48, dtype=torch.float64) + 0.5
    v, u = torch.meshgrid(centres, centres, indexing="ij")
    blobs = [torch.exp(-((u - cx) ** 2 + (v - cy) ** 2) / (2 * s**2)) for cx, cy, s in ((22, 25, 9), (27, 21, 12))]
    pose = torch.tensor([[0.13, 0.93, 0.52, 1.5, -2.0, 2.5], [0.61, 0.05, 0.97, -3.0, 1.0, 1.8]], dtype=torch.float64)
    if near:
        pose[:, 5] = 0.45
    return {"silhouette": torch.stack(blobs)[:, None], "pose": pose,
            "K": intrinsics_matrix(35.0 / 32.0 * 48, 48, dtype=torch.float64).expand(2, 3, 3).contiguous(),
            "weight": torch.rand(2, 1, 32, 32, 32, generator=g, dtype=torch.float64) - 0.3}


def hull_run(inputs: dict, device, dtype, sampling: str, pose_grad: str, samples_per_voxel: int) -> dict:
    """H and the gradients of Σ w·H w.r.t. silhouette and pose, computed on ``device`` in ``dtype``,
    returned on the CPU in float64."""
    from psvh.hull import VisualHull

    S = inputs["silhouette"].to(device, dtype, copy=True).requires_grad_(True)  # fresh leaves
    P = inputs["pose"].to(device, dtype, copy=True).requires_grad_(True)
    layer = VisualHull(32, sampling, samples_per_voxel, pose_grad)
    H = layer(S, P, inputs["K"].to(device, dtype))
    (H * inputs["weight"].to(device, dtype)).sum().backward()
    return {k: t.detach().to("cpu", torch.float64) for k, t in (("hull", H), ("grad_silhouette", S.grad),
                                                              ("grad_pose", P.grad))}


def compare_hull(a: dict, reference: dict, dtype: torch.dtype, discontinuous: bool) -> dict:
    """Per tensor of :func:`hull_run`: max |a − ref| ÷ max |ref| and the fraction of elements over the
    tolerance of ``dtype``; ``ok``. ``discontinuous`` (nearest sampling, or spv > 1): flips allowed."""
    out: dict = {}
    for key, ref in reference.items():
        scale = float(ref.abs().max()) or 1.0
        tol = HULL_TOL[dtype][key] * (10 if discontinuous and key == "grad_pose" else 1)
        err = (a[key] - ref).abs() / scale
        over = float((err > tol).double().mean())
        allowed = ALLOWED_FLIPS if discontinuous and key != "grad_pose" else 0.0
        out[key] = {"rel_max": float(f"{float(err.max()):.3g}"), "over_tol": round(over, 6), "tol": tol,
                    "ok": over <= allowed}
    out["ok"] = all(v["ok"] for v in out.values())
    return out


def hull_comparisons(device, reference_device="cpu", dtypes=(torch.float64, torch.float32),
                     reference_dtype: torch.dtype | None = None, cases=HULL_CASES, poses=(False, True)) -> list[dict]:
    """Each case (sampling, pose_grad, samples per voxel) at each pose (near: partly behind the camera) and
    dtype: ``device`` against ``reference_device`` in the same dtype (or in ``reference_dtype``)."""
    rows = []
    for near in poses:
        inputs = hull_inputs(near)
        for sampling, pose_grad, spv in cases:
            for dtype in dtypes:
                ref = hull_run(inputs, reference_device, reference_dtype or dtype, sampling, pose_grad, spv)
                got = hull_run(inputs, device, dtype, sampling, pose_grad, spv)
                low = torch.float32 if torch.float32 in (dtype, reference_dtype) else torch.float64
                rows.append({"case": f"{sampling}/{pose_grad}/spv{spv}/{'near' if near else 'far'}",
                             "dtype": str(dtype).removeprefix("torch."),
                             **compare_hull(got, ref, low, discontinuous=sampling == "nearest" or spv > 1)})
    return rows


def check_hull_devices(ctx: Context) -> dict:
    if ctx.device.type == "cpu":  # nothing to compare across devices: float32 against float64 instead
        rows = hull_comparisons("cpu", dtypes=(torch.float32,), reference_dtype=torch.float64)
    else:
        rows = hull_comparisons(ctx.device)
    bad = [r["case"] + "/" + r["dtype"] for r in rows if not r["ok"]]
    worst = max(rows, key=lambda r: max(r[k]["rel_max"] for k in ("hull", "grad_silhouette", "grad_pose")))
    figures = {"cases": len(rows), "failed": bad, "worst": f"{worst['case']}/{worst['dtype']}",
               # TF32 (on by default for cuDNN convolutions) rounds the paper pose gradient's conv3d to 10 bits
               "tf32": {"cudnn": torch.backends.cudnn.allow_tf32, "matmul": torch.backends.cuda.matmul.allow_tf32},
               "rows": rows}
    if bad:
        raise RuntimeError(f"{len(bad)} of {len(rows)} hull comparisons over tolerance: {bad}")
    return figures
