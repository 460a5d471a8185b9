"""Experiments on finstab, run from the command line: the paper's figures and tables on our
model (:mod:`finstab.experiments.paper`, ``python -m finstab reproduce``) and the speed
benchmark against the comparators (:mod:`finstab.experiments.bench`, ``python -m finstab
bench``), the wave forecaster folded into a preview policy
(:mod:`finstab.experiments.forecast_fold`, ``python -m finstab.experiments.forecast_fold``), the
signals' latency (:mod:`finstab.experiments.signals`), and the configuration files of the
manual's learning runs (:data:`CONFIGS`, which ``scripts/learn_vs_reference.sh`` trains on)."""

from pathlib import Path

#: The directory of the configuration files of the manual's learning runs (``preview5.toml``,
#: ``history16.toml`` …), installed with the package.
CONFIGS = Path(__file__).resolve().parent / "configs"
