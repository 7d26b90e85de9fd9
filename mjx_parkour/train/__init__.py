"""Phase 1, the scanned trainer behind ``python -m mjx_parkour.train``.

``train_step`` is the pure, jit-able step that one host call scans, over ``rollout`` and the
``stats`` it gathers; ``loop`` is the host loop that writes the rows (``metrics``' sinks) and the
checkpoints, distillation's too; ``train`` is a run: its directory, resume and ``main``.
"""
