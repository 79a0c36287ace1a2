"""Which numeric precision a Trainer runs in, chosen from the accelerator that runs it (never from the host
CPU when a GPU trains), and the ``psvh_precision`` resolver that the trainer configs use for it.

* CPU: ``bf16-mixed`` where the CPU has native bf16 matmuls (AMX or avx512_bf16: about 4× faster), else
  ``32-true``.
* CUDA: ``bf16-mixed`` on GPUs that support bf16 (Ampere and newer), else ``16-mixed``.
* ``auto``: CUDA when a GPU is visible, else the CPU rule.

The resolver is registered when :mod:`psvh` is imported, so every composition of ``conf/`` has it.
"""

from __future__ import annotations

import platform

from omegaconf import OmegaConf

_CUDA_NAMES = ("gpu", "cuda")


def cpu_name(cpuinfo: str | None = None) -> str:
    """The CPU's model name (``model name`` in /proc/cpuinfo, what ``lscpu`` prints), else
    :func:`platform.processor`. ``cpuinfo``: the text of /proc/cpuinfo (read when None). Every timing names it."""
    if cpuinfo is None:
        try:
            with open("/proc/cpuinfo") as fh:
                cpuinfo = fh.read()
        except OSError:
            cpuinfo = ""
    for line in cpuinfo.splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def cpu_precision(cpuinfo: str | None = None) -> str:
    """bf16 autocast where the CPU has native bf16 matmuls (AMX / avx512_bf16), float32 elsewhere.
    ``cpuinfo``: the text of /proc/cpuinfo (read when None)."""
    if cpuinfo is None:
        try:
            with open("/proc/cpuinfo") as fh:
                cpuinfo = fh.read()
        except OSError:
            return "32-true"
    return "bf16-mixed" if ("amx_bf16" in cpuinfo or "avx512_bf16" in cpuinfo) else "32-true"


def cuda_precision() -> str:
    """bf16-mixed on GPUs with bf16 support, 16-mixed on older ones. Where no GPU is visible (a config composed
    on a login node), bf16-mixed: the Trainer then fails on the missing GPU, not on the precision."""
    import torch

    if torch.cuda.is_available() and not torch.cuda.is_bf16_supported():
        return "16-mixed"
    return "bf16-mixed"


def accelerator_precision(accelerator: str = "cpu") -> str:
    """The precision for a Trainer ``accelerator`` (``cpu``, ``gpu``/``cuda`` or ``auto``)."""
    name = str(accelerator).lower()
    if name in _CUDA_NAMES:
        return cuda_precision()
    if name == "auto":
        import torch

        return cuda_precision() if torch.cuda.is_available() else cpu_precision()
    if name == "cpu":
        return cpu_precision()
    raise ValueError(f"no precision rule for trainer.accelerator={accelerator!r}; set trainer.precision explicitly")


def register_resolvers() -> None:
    OmegaConf.register_new_resolver("psvh_precision", accelerator_precision, replace=True)
