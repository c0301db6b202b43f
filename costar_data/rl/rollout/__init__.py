"""Acting: step the envs with the policy and turn what happened into a training batch.

``vec_env`` runs the envs (in-process or in worker processes), ``context`` gives each env its
context for the policy (the encoder's z over its last k transitions, or its τ), ``runner``
steps them and records episodes, ``buffer`` holds the epoch's steps until they become a
``Batch``, and ``worker`` is one share of the envs with its store segment; ``backends`` runs the
workers in the learner's process and ``ray_backend`` on Ray actors. The modules import no torch
at module level where a vector env's worker process imports them (``vec_env``).
"""
