"""Import MuJoCo MJX without its "Failed to import warp" lines.

``mujoco.mjx.warp`` prints ``Failed to import warp: ...`` and ``Failed to import
mujoco_warp: ...`` to stdout when the optional Warp backend (NVIDIA GPUs only) is not
installed, which reads as an error although MJX's JAX implementation works. :func:`import_mjx`
imports ``mujoco.mjx`` (and Brax, which imports it too) with stdout captured: those two lines
become one ``logging`` debug record of the ``envs`` logger ("MJX Warp backend unavailable"),
any other printed line is written to stdout unchanged, and exceptions propagate.
"""

from __future__ import annotations

import contextlib
import io
import logging
import sys

__all__ = ["import_mjx"]

_log = logging.getLogger("envs")
_WARP_LINES = ("Failed to import warp:", "Failed to import mujoco_warp:")


def import_mjx() -> None:
    """Import ``mujoco.mjx`` and ``brax.envs.base`` once, without the Warp import notices."""
    if "mujoco.mjx.warp" in sys.modules and "brax.envs.base" in sys.modules:
        return
    buf = io.StringIO()
    try:
        with contextlib.redirect_stdout(buf):
            import brax.envs.base  # noqa: F401
            import mujoco.mjx  # noqa: F401
    finally:
        warp, other = [], []
        for line in buf.getvalue().splitlines(keepends=True):
            (warp if line.startswith(_WARP_LINES) else other).append(line)
        if other:
            sys.stdout.write("".join(other))
        if warp:
            _log.debug("MJX Warp backend unavailable (%s)", " / ".join(s.strip() for s in warp))
