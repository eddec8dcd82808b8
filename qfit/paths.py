"""Where qfit keeps files of its own (not results): the per-user cache folder."""

from __future__ import annotations

import os
from pathlib import Path

ENV_CACHE_DIR = "QFIT_CACHE_DIR"


def user_cache_dir(env=None) -> Path:
    """``$QFIT_CACHE_DIR`` if set and non-empty, else ``${XDG_CACHE_HOME:-~/.cache}/qfit``."""
    env = os.environ if env is None else env
    override = env.get(ENV_CACHE_DIR)
    if override:
        return Path(override).expanduser()
    xdg = env.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(xdg) / "qfit"
