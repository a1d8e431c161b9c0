"""Importing the MuJoCo tasks prints nothing (``envs.mjx_import``)."""

from __future__ import annotations

import subprocess
import sys

import pytest

CODE = """
import logging, sys
logging.basicConfig(level=logging.DEBUG, stream=sys.stderr, format="%(name)s:%(message)s")
import envs.point_umaze, envs.fetch_reach
print("imported")
"""


@pytest.fixture(scope="module")
def run():
    out = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return out


def test_import_prints_nothing(run):
    assert run.stdout == "imported\n"  # no "Failed to import warp" lines


def test_warp_unavailable_is_one_debug_record(run):
    import importlib.util

    records = [line for line in run.stderr.splitlines() if line.startswith("envs:")]
    if importlib.util.find_spec("warp") is None:
        assert len(records) == 1 and "Warp backend unavailable" in records[0], records
    else:
        assert records == []
