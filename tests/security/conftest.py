"""The `pki` fixture: a throw-away CA and certificates, generated once per session (pki_support.py)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from pki_support import make_pki


@pytest.fixture(scope="session")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if shutil.which("openssl") is None:
        pytest.skip("needs the openssl CLI")
    directory = tmp_path_factory.mktemp("pki")
    make_pki(directory)
    return directory
