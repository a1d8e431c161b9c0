"""Shared pytest setup: the tests run on the CPU, float32, with the x64 flag off."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
