"""The experiment harness: grids of trials (the model, :mod:`~coalform.experiments.grid`; the
TOML file, :mod:`~coalform.experiments.grid_toml`), a resumable SQLite results store
(:mod:`~coalform.experiments.store`) and the runner that executes trials under OS-enforced
limits on a local process pool or a Dask cluster (:mod:`~coalform.experiments.runner`;
a grid of dynamic missions plays each mission through :mod:`~coalform.experiments.missions`).
"""

from __future__ import annotations

__all__: list[str] = []
