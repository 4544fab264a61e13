"""Where the benchmarks' data lies: the real captures (``shared/data``) and their references
(``shared/bench/real``), in ``$SAGO_SHARED_DATA`` and its ``../bench/real``, else in ``shared/`` beside
the repository. The one place that says so: the evaluations, the benchmarks and the tests ask here."""

from __future__ import annotations

import os
from pathlib import Path

ENV = "SAGO_SHARED_DATA"


def shared_data_dir() -> Path:
    """The real captures' folder: ``$SAGO_SHARED_DATA``, else ``shared/data`` beside the repository."""
    env = os.environ.get(ENV)
    return Path(env) if env else Path(__file__).resolve().parents[3] / "shared" / "data"


def bench_real_dir() -> Path:
    """The real-capture benchmark's folder (``targets.json`` and the reference selections):
    ``bench/real`` beside :func:`shared_data_dir`."""
    return shared_data_dir().parent / "bench" / "real"


def default_targets_path() -> Path:
    """The real-capture benchmark's targets file, ``targets.json`` in :func:`bench_real_dir`."""
    return bench_real_dir() / "targets.json"
