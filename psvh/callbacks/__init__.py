"""Lightning callbacks: run logging outside the LightningModules."""

from psvh.callbacks.rerun_logger import RerunLogger

__all__ = ["RerunLogger"]
