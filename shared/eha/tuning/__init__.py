"""FOPID tuning: the eq-61 objective, offline (simulation) and online (over Zenoh) MNM tuning.

* :mod:`eha.tuning.objective` -- eq 61, safety envelope and penalty, simulation adapter;
* :mod:`eha.tuning.results` -- the result file (settings, MNM checkpoint, evaluations);
* :mod:`eha.tuning.offline` -- tuning on the in-process simulation;
* :mod:`eha.tuning.online` -- tuning against a running controller over Zenoh;
* :mod:`eha.tuning.trial` -- controller-side trial-gain state machine (lease, revert).
"""
