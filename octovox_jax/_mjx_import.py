"""Import ``mujoco.mjx`` without its Warp notice.

MJX 3.17 prints ``Failed to import warp: ...`` and ``Failed to import mujoco_warp: ...`` to stdout
when it is imported without NVIDIA Warp, an optional backend octovox_jax does not use. Every
subpackage that reaches MJX (directly or through Brax) imports this module first (importing it runs
:func:`import_mjx`), so that a user's first lines of output are ours; anything else printed during
the import still gets through.
"""

from __future__ import annotations

import contextlib
import io
import sys

_NOTICES = ("Failed to import warp:", "Failed to import mujoco_warp:")


def import_mjx() -> None:
    """Import ``mujoco.mjx`` once, dropping only its two Warp notices from stdout."""
    if "mujoco.mjx" in sys.modules:
        return
    captured = io.StringIO()
    with contextlib.redirect_stdout(captured):
        import mujoco.mjx  # noqa: F401
    rest = [line for line in captured.getvalue().splitlines() if not line.startswith(_NOTICES)]
    if rest:
        print("\n".join(rest))


import_mjx()
