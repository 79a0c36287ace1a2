"""Shared fixtures. The real R2N2 samples live beside the checkout, in ``../shared/data``."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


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
