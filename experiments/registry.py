"""The registry of ``tawe experiment NAME``: ``EXPERIMENTS`` maps
each name to its ``run(out_dir, *, quick, progress) -> dict``; ``VARIANTS_OF`` the experiments
that take ``--variant`` (their ``run`` takes ``variant=``) to the names they accept; ``ON_DASK``
the experiments whose cases run as Dask tasks (``--scheduler``, ``--workers``: their ``run``
takes ``scheduler=`` and ``workers=``, tawe_lab.study)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from experiments import (
    arm4d,
    crosscheck,
    hardware_passive,
    loop_margins,
    plant_checks,
    protocol_blocks,
    robustness,
    tawe_control,
    vme_studies,
    wki_studies,
    workspace,
)

__all__ = ["EXPERIMENTS", "ON_DASK", "VARIANTS_OF"]

EXPERIMENTS: dict[str, Callable[..., dict[str, Any]]] = {
    "workspace": workspace.run,
    "crosscheck": crosscheck.run,
    "plant-checks": plant_checks.run,
    "wki-classify": wki_studies.run_classify,
    "wki-full": wki_studies.run_full,
    "wki-wkmt": wki_studies.run_wkmt,
    "wki-exo": wki_studies.run_exo,
    "vme-synth": vme_studies.run_synth,
    "vme-horizon": vme_studies.run_horizon,
    "vme-noise": vme_studies.run_noise,
    "vme-transient": vme_studies.run_transient,
    "vme-offband": vme_studies.run_offband,
    "vme-tune": vme_studies.run_tune,
    "arm4d": arm4d.run,
    "tawe-control": tawe_control.run,
    "robustness": robustness.run,
    "loop-margins": loop_margins.run,
    "hardware-passive": hardware_passive.run,
    "protocol-blocks": protocol_blocks.run,
}

VARIANTS_OF: dict[str, tuple[str, ...]] = {"robustness": tuple(robustness.VARIANTS)}

ON_DASK: frozenset[str] = frozenset({"robustness", "tawe-control", "vme-synth", "wki-full"})
