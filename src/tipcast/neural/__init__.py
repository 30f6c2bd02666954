"""What a running neural estimator needs, shared by the estimator, the runtime and the trainer.

- ``features``: the per-tick input channels, their training statistics, and window assembly;
- ``prior``: the damped-velocity prior the network corrects;
- ``windows``: many streams' windows at once (training, batched estimation);
- ``registry`` (no torch) / ``models``: the models by name, their defaults, ``build_model``;
- ``linear_stage``: the closed-form linear map under every network (its fit is in ``tipcast.training``);
- ``projection``: the optional constraint projection of a forecast;
- ``checkpoint``: weights-only checkpoint files; ``forecast``: the batched forecast call.

Imports run one way: ``estimators → neural ← training``; nothing here imports ``estimators``,
``training``, ``benchmark`` or ``runtime``. Submodules are imported explicitly (``tipcast.neural.registry``
must not pull torch in).
"""
