"""The protocol (``../shared/docs/PROTOCOL.md``) in one place: the split and folds, the fit streams every
estimator is fitted on, the test streams and their K traces, and the metrics.

Used by evaluation, the benchmark grid, the live demo and the latency benchmark alike; it imports only
``kinematics`` and ``network``.
"""
