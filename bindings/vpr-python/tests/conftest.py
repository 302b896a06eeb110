"""Shared fixtures of the Python tests: the shared datasets, the `vpr` binary the results are
compared with, and a runner for it. `cargo xtask python` sets VPR_BIN and VPR_REPO; under CI a
missing dataset fails the test instead of skipping it."""

import json
import os
import subprocess
from pathlib import Path
from typing import Any

import pytest


def _shared() -> Path:
    shared = Path(os.environ.get("VPR_SHARED", Path(__file__).parents[3] / "../shared"))
    if not (shared / "datasets").is_dir():
        if os.environ.get("CI"):
            pytest.fail(f"no shared datasets at {shared} (set VPR_SHARED)")
        pytest.skip(f"no shared datasets at {shared}")
    return shared.resolve()


@pytest.fixture(scope="session")
def shared() -> Path:
    return _shared()


@pytest.fixture(scope="session")
def datasets(shared: Path) -> Path:
    return shared / "datasets"


@pytest.fixture(scope="session")
def repo() -> Path:
    return Path(os.environ.get("VPR_REPO", Path(__file__).parents[3])).resolve()


class Vpr:
    """Runs the `vpr` binary in a folder of its own, with its own artifact store."""

    def __init__(self, binary: Path, cwd: Path, repo: Path) -> None:
        self.binary = binary
        self.cwd = cwd
        self.env = dict(os.environ, VPR_MANIFESTS=str(repo / "data-manifests"))

    def __call__(self, *args: str) -> str:
        done = subprocess.run(
            [str(self.binary), "--quiet", "--artifacts", str(self.cwd / "artifacts"), *args],
            cwd=self.cwd,
            env=self.env,
            capture_output=True,
            text=True,
            timeout=900,
        )
        assert done.returncode == 0, f"vpr {' '.join(args)} failed:\n{done.stderr}"
        return done.stdout

    def json(self, *args: str) -> Any:
        return json.loads(self(*args))


@pytest.fixture(scope="session")
def vpr(tmp_path_factory: pytest.TempPathFactory, repo: Path) -> Vpr:
    binary = Path(os.environ.get("VPR_BIN", repo / "target/debug/vpr"))
    if not binary.is_file():
        pytest.fail(f"no vpr binary at {binary} (cargo build -p vpr-cli, or set VPR_BIN)")
    return Vpr(binary, tmp_path_factory.mktemp("vpr"), repo)
