"""The figure of a ``tawe sim`` run (``--plot OUT.png``): what a person checks first."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from experiments.plotting import plt, save
from tawe_lab.sim import DOFS, SimResult

__all__ = ["plot_simulation"]


def plot_simulation(res: SimResult, path: str | Path, *, title: str = "") -> str:
    """Four rows: per DOF the true wrist angle (exo on and, if run, off) with the intended
    motion and the reference; the servo torques; the tremor-band spectra on vs off."""
    from scipy.signal import welch

    ch = res.run.channels()
    t = ch["t_s"]
    base = res.baseline.channels() if res.baseline is not None else None
    fs = 1.0 / float(np.median(np.diff(t))) if t.size > 1 else 250.0
    fig, ax = plt.subplots(4, 1, figsize=(11, 10), gridspec_kw={"height_ratios": [2, 2, 1.3, 1.6]})
    for j, dof in enumerate(DOFS):
        a = ax[j]
        if base is not None:
            a.plot(t, np.degrees(base["sim_rho_true_rad"][:, j]), color="0.7", lw=0.8, label="exo off")
        a.plot(t, np.degrees(ch["sim_rho_true_rad"][:, j]), color="C0", lw=0.8, label="exo on (true)")
        a.plot(t, np.degrees(ch["sim_rho_intended_rad"][:, j]), "k--", lw=1.0, label="intended")
        a.plot(t, np.degrees(ch["r_rad"][:, j]), color="C3", lw=0.8, alpha=0.8, label="reference r")
        a.set_ylabel(f"ρ_{dof} (°)")
        a.legend(fontsize=7, ncol=4, loc="upper right")
    ax[2].plot(t, ch["u_out_nm"][:, 0], lw=0.7, label="servo 1")
    ax[2].plot(t, ch["u_out_nm"][:, 1], lw=0.7, label="servo 2")
    ax[2].set_ylabel("u_exo (N·m)")
    ax[2].set_xlabel("t (s)")
    ax[2].legend(fontsize=7, loc="upper right")
    w0 = res.summary.get("analysis_window_s", [0.0, 0.0])[0]  # type: ignore[index]
    seg = t >= float(w0)  # type: ignore[arg-type]
    if int(np.sum(seg)) > 64:
        for j, dof in enumerate(DOFS):
            f, p = welch(ch["sim_rho_true_rad"][seg, j], fs=fs, nperseg=min(512, int(np.sum(seg))))
            ax[3].semilogy(f, p, color=f"C{j}", label=f"{dof} on")
            if base is not None:
                fb, pb = welch(base["sim_rho_true_rad"][seg, j], fs=fs, nperseg=min(512, int(np.sum(seg))))
                ax[3].semilogy(fb, pb, color=f"C{j}", ls=":", label=f"{dof} off")
        ax[3].axvspan(3.0, 12.0, color="0.9", zorder=0)
        ax[3].set_xlim(0, 20)
        ax[3].set_xlabel("frequency (Hz)  [shaded: tremor band]")
        ax[3].set_ylabel("PSD (rad²/Hz)")
        ax[3].legend(fontsize=7, ncol=4)
    red = res.summary.get("tremor_power_reduction")
    sub = ""
    if isinstance(red, dict):
        parts = [f"{k} {100 * v:.1f} %" for k, v in red.items() if isinstance(v, float)]
        sub = " — tremor-band power reduction " + ", ".join(parts)
    fig.suptitle((title or "tawe sim") + sub, fontsize=9)
    fig.tight_layout()
    return save(fig, Path(path))
