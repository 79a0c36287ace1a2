"""Shared fixtures. The real R2N2 samples live beside the checkout, in ``../shared/data``."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _share_the_cores_between_workers() -> None:
    """Under pytest-xdist (``make test``: a worker per core) each worker, and every process it starts, gets its
    share of the cores as its thread count: each of them at torch's default (all cores) would oversubscribe the
    CPU, and its spinning OpenMP threads cost more than the second worker gains. Set here, at import, before
    any test module imports torch; a thread count the caller set is kept."""
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "0"))
    if workers > 1:
        for var in THREAD_VARS:
            os.environ.setdefault(var, str(max(1, (os.cpu_count() or 1) // workers)))


_share_the_cores_between_workers()


def pytest_collection_modifyitems(items):
    """The ``slow`` end-to-end tests first (a stable sort keeps the order otherwise): run last, the longest of
    them would leave one xdist worker busy while the other idles."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


@pytest.fixture(scope="session", autouse=True)
def shared_dataset_cache(tmp_path_factory):
    """One cache folder (generated datasets, decoded renderings) for every ``python -m psvh.run`` a test starts:
    the smoke dataset is generated once per session instead of once per test (generation is deterministic and
    keyed by its parameters, so sharing it changes no result). A PSVH_CACHE_DIR set by the caller is kept."""
    import os

    with pytest.MonkeyPatch.context() as mp:
        if "PSVH_CACHE_DIR" not in os.environ:
            mp.setenv("PSVH_CACHE_DIR", str(tmp_path_factory.mktemp("psvh_cache")))
        yield Path(os.environ["PSVH_CACHE_DIR"])


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data`` relative to the repository root; skips the test when it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip("../shared/data is absent: the real R2N2 samples live beside the checkout")
    return SHARED_DATA


@pytest.fixture(scope="session")
def real_r2n2_root(shared_data: Path) -> Path:
    """The 7 real R2N2 models (one per category) in the on-disk R2N2 layout."""
    root = shared_data / "r2n2_real"
    if not root.is_dir():
        pytest.skip(f"{root} is absent: the real R2N2 samples live beside the checkout")
    return root


# ------------------------------------------------------------------ pipeline fixtures (config, stages, pipeline)
REPO_ROOT = Path(__file__).resolve().parents[1]
CONF_DIR = REPO_ROOT / "conf"
TINY_CATEGORIES = ("car", "chair")


@pytest.fixture(scope="session")
def tiny_r2n2(tmp_path_factory) -> Path:
    """A generated R2N2 tree shared by the config, stage and pipeline tests: car + chair, 3 models each
    (split.json: 1 train, 1 val, 1 test per category), 4 rendered views per model."""
    from psvh.data.generate import generate_dataset

    root = tmp_path_factory.mktemp("tiny_r2n2")
    return generate_dataset(root, models_per_category=3, seed=0, workers=1, categories=list(TINY_CATEGORIES),
                            progress=False, views=4)


@pytest.fixture(scope="session")
def tiny_overrides(tiny_r2n2: Path) -> list[str]:
    """Overrides shrinking the real config to the tiny dataset: 2 views, batch 2, 1 step per stage, one
    validation batch, no progress bar (so the whole chain trains in seconds on a CPU)."""
    return [f"data.root={tiny_r2n2}", "data.generate=null", f"data.categories=[{','.join(TINY_CATEGORIES)}]",
            "data.views=2", "data.batch_size=2", "data.eval_batch_size=4",
            "training.checkpoint_every_n_steps=1",
            "training.coarse.max_steps=1", "training.coarse.val_check_interval=1",
            "training.refine.max_steps=1", "training.refine.val_check_interval=1",
            "training.finetune.max_steps=1", "training.finetune.val_check_interval=1",
            "trainer.limit_val_batches=1", "trainer.log_every_n_steps=1", "+trainer.enable_progress_bar=false",
            "~callbacks.progress_bar", "callbacks.rerun.num_samples=2",
            "choose_thresholds_on_val=false"]  # two extra evaluations per run; tests of it turn it on


@pytest.fixture(scope="session")
def compose_psvh(tmp_path_factory):
    """``compose_psvh(*overrides, output_root=None, output_dir=None)`` → the real config composed outside a
    Hydra app (``paths.output_dir`` would interpolate ``${hydra:runtime.output_dir}``, so it is set here)."""
    from hydra import compose, initialize_config_dir

    import psvh  # noqa: F401  registers the psvh_precision resolver

    default_root = tmp_path_factory.mktemp("psvh_out")

    def _compose(*overrides: str, output_root: Path | None = None, output_dir: Path | None = None):
        root = Path(output_root or default_root)
        paths = [f"paths.output_root={root}", f"paths.output_dir={output_dir or root / 'run'}"]
        with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
            return compose(config_name="config", overrides=[*paths, *overrides])

    return _compose
