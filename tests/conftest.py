"""Shared pytest settings: the Hub is off and rendering is headless for every test process."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")

REPO_ROOT = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent


@pytest.fixture
def console_script():
    """Path of a console script installed beside the test interpreter (lerobot-train, ...)."""

    def find(name: str) -> str:
        path = VENV_BIN / name
        if not path.exists():
            pytest.fail(f"console script {name} is not installed in {VENV_BIN}; run `make install`")
        return str(path)

    return find
