"""Matplotlib set-up shared by the studies: non-interactive backend, one style."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

__all__ = ["plt", "save"]


def save(fig: Any, path: Path) -> str:
    """Save a figure as PNG (150 dpi) and close it; returns the path as a string."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if fig.get_layout_engine() is None:  # keep colour bars and labels of neighbouring axes apart
        fig.tight_layout()
    fig.savefig(path, dpi=150, bbox_inches="tight")
    plt.close(fig)
    return str(path)
