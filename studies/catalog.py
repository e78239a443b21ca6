"""The built-in studies, registered in :data:`studies.spec.STUDIES` on import.

Each study module defines its grid (full and ``--quick`` presets) and registers one :class:`Study`.
"""

from __future__ import annotations

import importlib

__all__ = ["STUDY_MODULES"]

#: Modules that register a study when imported.
STUDY_MODULES: tuple[str, ...] = ("studies.paper_cliffwalking", "studies.sample_efficiency",
                                  "studies.classical_vs_learned", "studies.horizon_bound",
                                  "studies.paper_deep", "studies.precision_parity",
                                  "studies.more_seeds", "studies.safety_filter")

for _name in STUDY_MODULES:
    importlib.import_module(_name)
