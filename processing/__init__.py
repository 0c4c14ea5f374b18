"""processing — the estimators and the controller: pure, deterministic functions of their inputs.

Imports nothing else of rovlog's. Every stage is ``arrays in, arrays out``; the estimator, tracker and
controller share one shape, ``step(state, inputs) -> (state, outputs)``.
"""
