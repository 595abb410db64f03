"""``tawe experiment workspace``: controllability maps of Fig. 2.8 (eq. 2.47-2.48).

Two geometries are mapped:

* ``configs`` — the conceptual design that Fig. 2.8 analyses: the exoskeleton chain of
  Table 2.1 (E1→L1 [−6.8, 1.2, 0] cm then 2.15 cm along z, L5→L6 only d_x, L6→E2
  [0, −3, −0.5] cm) on the published hand geometry;
* ``published_geometry_configs`` — the parameter sheet's prototype chain (which adds a
  −2.5 cm z offset between L5 and L6 and a different E2 offset).

Each for the first-RUD-then-WFE and first-WFE-then-RUD wrists and (d_y, d_x) = (0, 0) and
(3 cm, 1 cm), the Euler-joint offsets between L4-L5 and L5-L6.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from experiments.plotting import plt, save
from tawe_engine.dynamics.workspace import ENVELOPE_RUD_RAD, ENVELOPE_WFE_RAD, WorkspaceMap, workspace_map
from tawe_engine.kinematics.wrist import WristModel
from tawe_engine.params import TaweParams

__all__ = ["run", "table_2_1_params"]

OFFSETS = ((0.0, 0.0), (0.03, 0.01))
MODELS = ("frtw", "fwtr")


def table_2_1_params(base: TaweParams | None = None) -> TaweParams:
    """The exoskeleton chain of Table 2.1 (conceptual design) on the published hand geometry."""
    return replace(base or TaweParams(), l21xyz=(-0.068, 0.012, 0.0215), l25=0.0, l13=(0.0, -0.03, -0.005))


def _plot(ax: Any, m: WorkspaceMap, title: str) -> Any:
    R, W = np.meshgrid(m.rud_rad, m.wfe_rad)
    pcm = ax.pcolormesh(R, W, m.ratio, vmin=0.0, vmax=1.0, cmap="viridis", shading="nearest")
    ax.contour(R, W, np.nan_to_num(m.ratio, nan=0.0), levels=[0.25], colors="k", linewidths=1.2)
    ax.contour(R, W, np.nan_to_num(m.abs_eig1, nan=0.0), levels=[0.25], colors="k", linestyles="--", linewidths=1.0)
    th = np.linspace(0, 2 * np.pi, 400)
    rs = np.where(np.sin(th) >= 0, ENVELOPE_RUD_RAD[1], -ENVELOPE_RUD_RAD[0])
    ax.plot(rs * np.sin(th), ENVELOPE_WFE_RAD * np.cos(th), "r:", linewidth=1.5)
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("RUD (rad)")
    ax.set_ylabel("WFE (rad)")
    return pcm


def _map_set(
    params: TaweParams, step_deg: float, progress: Any, base_done: int, grand_total: int
) -> list[tuple[str, tuple[float, float], WorkspaceMap]]:
    out: list[tuple[str, tuple[float, float], WorkspaceMap]] = []
    for model in MODELS:
        for off in OFFSETS:
            k = base_done + len(out)

            def prog(done: int, total: int, k: int = k) -> None:
                progress(k * total + done, grand_total * total)

            m = workspace_map(params.with_offsets(d_y=off[0], d_x=off[1]), WristModel(model), step_deg=step_deg, progress=prog)
            out.append((model, off, m))
    return out


def _configs(maps: list[tuple[str, tuple[float, float], WorkspaceMap]], png: dict[str, str], prefix: str) -> list[dict[str, Any]]:
    rows = []
    for model, off, m in maps:
        s = m.summary()
        ratio_in = m.ratio[m.envelope & np.isfinite(m.ratio)]
        rows.append(
            {
                "model": model,
                "offsets_m": [off[0], off[1]],
                "fraction_ratio_above_0_5_in_envelope": s["fraction_ratio_above_0_5_in_envelope"],
                "fraction_ratio_below_0_25_in_envelope": float(np.mean(ratio_in < 0.25)) if ratio_in.size else float("nan"),
                "min_abs_eig1_in_envelope": s["min_abs_eig1_in_envelope"],
                "min_ratio_in_envelope": s["min_ratio_in_envelope"],
                "unreachable_in_envelope": s["unreachable_in_envelope"],
                "png": png[prefix],
            }
        )
    return rows


def run(out_dir: Path, *, quick: bool = False, progress: Any = None) -> dict[str, Any]:
    """Compute the maps, write the PNGs into out_dir and return the JSON document."""
    step = 5.0 if quick else 2.0
    prog = progress or (lambda d, t: None)
    sets = {
        "table_2_1": _map_set(table_2_1_params(), step, prog, 0, 8),
        "published": _map_set(TaweParams(), step, prog, 4, 8),
    }
    png: dict[str, str] = {}
    for name, maps in sets.items():
        fig, axes = plt.subplots(2, 2, figsize=(9, 8), sharex=True, sharey=True)
        pcm: Any = None
        for ax, (model, off, m) in zip(axes.ravel(), maps, strict=True):
            pcm = _plot(ax, m, f"{model.upper()}  d_y = {off[0] * 100:.0f} cm, d_x = {off[1] * 100:.0f} cm")
        fig.colorbar(pcm, ax=axes, label="|z1| / |z2|  (eq. 2.48)")
        fig.suptitle(
            f"Eigenvalue-norm ratio of J_u,exo ({'Table 2.1' if name == 'table_2_1' else 'published prototype'} geometry); solid: ratio 0.25, "
            "dashed: |z1| = 0.25, red: circumduction envelope",
            fontsize=9,
        )
        png[name] = save(fig, out_dir / f"workspace_{name}.png")
    return {
        "experiment": "workspace",
        "quick": quick,
        "grid_step_deg": step,
        "envelope": {"wfe_deg": [-65.0, 65.0], "rud_deg": [-40.0, 25.0]},
        "configs": _configs(sets["table_2_1"], png, "table_2_1"),
        "published_geometry_configs": _configs(sets["published"], png, "published"),
        "plots": list(png.values()),
    }
