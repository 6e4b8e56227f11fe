"""Shared fixtures for the end-to-end tests: the `sd360` binary, built once if needed."""
import os
import pathlib
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def sd360_bin():
    """Path to the sd360 binary (SD360_BIN, or the workspace's debug build)."""
    path = pathlib.Path(os.environ.get("SD360_BIN", ROOT / "target" / "debug" / "sd360"))
    if "SD360_BIN" not in os.environ:
        subprocess.run(["cargo", "build", "-q", "--workspace"], cwd=ROOT, check=True)
    assert path.exists(), f"sd360 binary not found at {path}"
    return path


@pytest.fixture(scope="session")
def sd360(sd360_bin):
    """Runs the sd360 binary; fails the test on a non-zero exit unless check=False."""
    path = sd360_bin

    def run(*args, check=True):
        proc = subprocess.run([str(path), *map(str, args)], capture_output=True, text=True)
        if check and proc.returncode != 0:
            raise AssertionError(f"sd360 {' '.join(map(str, args))} failed: {proc.stderr}")
        return proc

    return run
