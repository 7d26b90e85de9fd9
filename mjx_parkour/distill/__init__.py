"""Phase 2, behind ``python -m mjx_parkour.distill``: a trained teacher distilled into a student
that sees a depth camera.

``distill`` is the distillation (its step, run and command) on the trainer's host loop;
``depth_student`` the student of a run: its config, state, checkpoint items, loading, frame step.
"""
