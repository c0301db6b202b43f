"""The update rules: what one epoch's ``Batch`` does to the actor and the critics.

``crpo`` (COSTAR, MCRPO) takes, per sample, the reward or the negated cost advantage by whether
that sample's task keeps its τ, and steps along it with ``natural_gradient`` (a TRPO step);
``cup`` (MCUP) keeps one Lagrange multiplier per task and projects. Both fit the critics with
``value_fit``; ``batch`` is the epoch's samples, with ``gae`` advantages, as ``rollout`` hands
them over. Nothing here steps an env or touches a store.
"""
