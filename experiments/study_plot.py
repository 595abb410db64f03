"""The figure of a batch study (``tawe study``): each headline metric against each axis, one
point per case, so a person sees which input moves what."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from experiments.plotting import plt, save

__all__ = ["plot_study"]

PANELS = (
    ("tremor-band power reduction (%)", ("tremor_power_reduction.wfe", "tremor_power_reduction.rud"), 100.0),
    ("voluntary tracking RMS (°)", ("voluntary_tracking_rms_rad.wfe", "voluntary_tracking_rms_rad.rud"), 180.0 / math.pi),
    ("max |u_exo| (N·m)", ("max_abs_u_exo_nm",), 1.0),
)
COLOURS = {"wfe": "tab:blue", "rud": "tab:orange"}


def _position(values: list[Any]) -> tuple[list[float], list[str] | None]:
    """Numeric axis values as they are; anything else (wrist models, lists) as categories."""
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        return [float(v) for v in values], None
    labels = list(dict.fromkeys(str(v) for v in values))
    return [float(labels.index(str(v))) for v in values], labels


def plot_study(rows: list[dict[str, Any]], axes: list[str], path: Path, *, title: str) -> str:
    ok = [r for r in rows if r.get("error") is None]
    fig, grid = plt.subplots(len(axes), len(PANELS), figsize=(4.2 * len(PANELS), 2.8 * len(axes)), squeeze=False)
    for i, key in enumerate(axes):
        x, labels = _position([r.get(f"input.{key}") for r in ok])
        for j, (name, metrics, scale) in enumerate(PANELS):
            ax = grid[i][j]
            for m in metrics:
                y = [float(r[m]) * scale if isinstance(r.get(m), int | float) else math.nan for r in ok]
                dof = m.rsplit(".", 1)[-1]
                ax.plot(x, y, "o", ms=4, alpha=0.7, color=COLOURS.get(dof, "tab:green"), label=dof if len(metrics) > 1 else None)
            if labels is not None:
                ax.set_xticks(range(len(labels)), labels, rotation=20, fontsize=7)
                ax.set_xlim(-0.5, len(labels) - 0.5)
            ax.set_xlabel(key, fontsize=8)
            if i == 0:
                ax.set_title(name, fontsize=9)
            if len(metrics) > 1 and i == 0 and j == 0:
                ax.legend(fontsize=7)
            ax.grid(alpha=0.3)
    n_failed = len(rows) - len(ok)
    fig.suptitle(f"{title}: {len(ok)} cases" + (f" ({n_failed} failed, not shown)" if n_failed else ""), fontsize=10)
    return save(fig, path)
