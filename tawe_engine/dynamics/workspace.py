"""Workspace and controllability of TAWE (eq. 2.47-2.48, Fig. 2.8).

At each wrist pose the chain is closed and J_u,exo = Λ[servo joints, :] (2×2, rows servo
joints 1-2, columns [ρ_WFE, ρ_RUD]) is formed. Its eigenvalues z₁, z₂ (|z₁| ≤ |z₂|, possibly a
complex pair) give the ratio f = |z₁|/|z₂| (eq. 2.48); full actuation needs rank 2 (eq. 2.47).

The circumduction envelope of the text passes through ±65° WFE and −40°/+25° RUD; we model it
as the union of four quarter-ellipses with those semi-axes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tawe_engine.errors import ClosureError
from tawe_engine.kinematics.closure import ChainClosure
from tawe_engine.kinematics.tawe_chain import ACTUATED_Q, EXO_Q, WRIST_Q, build_tawe_tree
from tawe_engine.kinematics.wrist import WristModel
from tawe_engine.params import TaweParams

__all__ = ["WorkspaceMap", "eigen_ratio", "in_circumduction_envelope", "workspace_map"]

Array = NDArray[np.float64]

ENVELOPE_WFE_RAD = np.radians(65.0)
ENVELOPE_RUD_RAD = (np.radians(-40.0), np.radians(25.0))


def in_circumduction_envelope(wfe: Array, rud: Array) -> Array:
    """Boolean mask of poses inside the approximate circumduction envelope (Fig. 2.8)."""
    r_semi = np.where(np.asarray(rud) >= 0.0, ENVELOPE_RUD_RAD[1], -ENVELOPE_RUD_RAD[0])
    return np.asarray((np.asarray(wfe) / ENVELOPE_WFE_RAD) ** 2 + (np.asarray(rud) / r_semi) ** 2 <= 1.0)


def eigen_ratio(J: NDArray[np.floating[Any]]) -> tuple[float, float]:
    """(f = |z₁|/|z₂|, |z₁|) for the eigenvalues of a 2×2 matrix (eq. 2.48)."""
    z = np.linalg.eigvals(J)
    a = np.sort(np.abs(z))
    return (float(a[0] / a[1]) if a[1] > 0.0 else 0.0), float(a[0])


@dataclass(frozen=True)
class WorkspaceMap:
    """Grids (n_wfe, n_rud) of f and |z₁| (NaN where the chain cannot close)."""

    wfe_rad: Array
    rud_rad: Array
    ratio: Array
    abs_eig1: Array
    envelope: Array

    def summary(self) -> dict[str, float]:
        inside = self.envelope & np.isfinite(self.ratio)
        n_env = int(np.sum(self.envelope))
        ratio_in = self.ratio[inside]
        return {
            "fraction_ratio_above_0_5_in_envelope": float(np.sum(ratio_in > 0.5) / n_env) if n_env else float("nan"),
            "min_abs_eig1_in_envelope": float(np.min(self.abs_eig1[inside])) if inside.any() else float("nan"),
            "min_ratio_in_envelope": float(np.min(ratio_in)) if inside.any() else float("nan"),
            "unreachable_in_envelope": int(n_env - np.sum(inside)),
        }


def workspace_map(
    params: TaweParams,
    wrist: WristModel,
    *,
    wfe_deg: tuple[float, float] = (-85.0, 85.0),
    rud_deg: tuple[float, float] = (-45.0, 30.0),
    step_deg: float = 2.5,
    progress: object | None = None,
) -> WorkspaceMap:
    """Map f and |z₁| over a WFE × RUD grid, sweeping rows from the neutral pose outwards so
    each closure is warm-started from a neighbour. ``progress`` is called with (done, total)."""
    wfe = np.radians(np.arange(wfe_deg[0], wfe_deg[1] + 1e-9, step_deg))
    rud = np.radians(np.arange(rud_deg[0], rud_deg[1] + 1e-9, step_deg))
    closure = ChainClosure(build_tawe_tree(params, wrist))
    ratio = np.full((wfe.size, rud.size), np.nan)
    eig1 = np.full((wfe.size, rud.size), np.nan)
    i0 = int(np.argmin(np.abs(wfe)))
    j0 = int(np.argmin(np.abs(rud)))
    order_i = [i0] + [i for k in range(1, wfe.size) for i in (i0 + k, i0 - k) if 0 <= i < wfe.size]
    order_j = [j0] + [j for k in range(1, rud.size) for j in (j0 + k, j0 - k) if 0 <= j < rud.size]
    done = 0
    total = wfe.size * rud.size
    ind, dep = list(WRIST_Q), list(EXO_Q)
    act = [EXO_Q.index(a) for a in ACTUATED_Q]
    for i in order_i:
        for j in order_j:
            try:
                # continuation from the last solved pose (ChainClosure keeps it)
                res = closure.solve(np.array([wfe[i], rud[j]]))
                _, J, _ = closure.evaluate(res.q, np.zeros_like(res.q))
                L = -np.linalg.solve(J[:, dep], J[:, ind])  # eq. 2.23
                ratio[i, j], eig1[i, j] = eigen_ratio(L[act, :])
            except ClosureError:
                pass
            done += 1
            if progress is not None and done % 50 == 0:
                progress(done, total)  # type: ignore[operator]
    W, Rg = np.meshgrid(wfe, rud, indexing="ij")
    return WorkspaceMap(wfe_rad=wfe, rud_rad=rud, ratio=ratio, abs_eig1=eig1, envelope=in_circumduction_envelope(W, Rg))
