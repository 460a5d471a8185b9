"""Experiments on finstab, run from the command line: the paper's figures and tables on our
model (:mod:`finstab.experiments.paper`, ``python -m finstab reproduce``) and the speed
benchmark against the comparators (:mod:`finstab.experiments.bench`, ``python -m finstab
bench``)."""
