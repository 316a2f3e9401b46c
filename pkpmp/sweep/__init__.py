"""Studies: one task run over a grid or a seeded sample of parameters, on an existing engine (docs/sweeps.md).

- :mod:`pkpmp.sweep.spec` -- the study file (YAML): axes, fixed parameters, batches; checked on load;
- :mod:`pkpmp.sweep.tasks` -- what a cell does (``pmp``, ``paper``, ``train``, ``calibrate``, ``workspace``);
- :mod:`pkpmp.sweep.engines` -- where cells run: this process, local processes, Ray;
- :mod:`pkpmp.sweep.runner` -- the store of finished cells, the results table and plot;
- :mod:`pkpmp.sweep.shipped` -- the studies that ship with pkpmp (``pkpmp sweep --list``).
"""

from pkpmp.sweep.engines import ENGINES
from pkpmp.sweep.runner import StudyResult, cell_key, run_study
from pkpmp.sweep.shipped import shipped_studies
from pkpmp.sweep.spec import Study, load_study, study_from_dict
from pkpmp.sweep.tasks import TASKS

__all__ = [
    "ENGINES",
    "TASKS",
    "Study",
    "StudyResult",
    "cell_key",
    "load_study",
    "run_study",
    "shipped_studies",
    "study_from_dict",
]
