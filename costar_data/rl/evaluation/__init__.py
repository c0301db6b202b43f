"""Evaluation of trained policies: ``costar-eval`` and the loop's evaluation curve.

``evaluate`` runs a deterministic policy on a task's episodes, ``curve`` is the cheap
fixed-task evaluation the loop records every few epochs, ``report`` writes the tables and
plots, and ``cli`` is ``costar-eval``.
"""
