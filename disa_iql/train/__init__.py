"""Offline training app (``python -m disa_iql.train``, config ``conf/train.yaml``).

Modules: ``config`` (structured configs, validation), ``checkpoint`` (atomic, weights-only
checkpoints and RNG state), ``loop`` (the training loop shared by every algorithm), ``app``
(run setup and the Hydra entry point), ``summary_callback`` (multirun summary table),
``evaluate`` (the CLI evaluating a checkpoint, ``disa-evaluate``).
"""
