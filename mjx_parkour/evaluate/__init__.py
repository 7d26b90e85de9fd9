"""Evaluation, behind ``python -m mjx_parkour.evaluate``: a trained policy on an unseen course.

``evaluate`` holds the benchmarks and protocols and the command; ``course`` the course and its
scanned rollout; ``report`` the rows' summaries; ``student_eval`` a depth student (phase 2) on
the same course; ``picture`` the course's top-down picture.
"""
