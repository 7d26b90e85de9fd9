"""Shared helpers of the benchmark scripts: device name, commit, timing of a jitted function."""

from __future__ import annotations

import datetime
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import jax

from envs import a1
from mjx_parkour import config


def device_name() -> str:
    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', d.platform)} x{jax.device_count()}"


def commit() -> str:
    """Short HEAD hash (+ '-dirty'); on a copy without .git, the hash in ./.device_commit
    (write it before a device call: `git rev-parse --short HEAD > .device_commit`)."""
    repo = Path(__file__).resolve().parents[1]
    if os.environ.get("MJX_PARKOUR_COMMIT"):  # set by benchmarks/gpu_call.sh from the marker
        return os.environ["MJX_PARKOUR_COMMIT"]
    marker = repo / ".device_commit"
    if not (repo / ".git").exists() and marker.exists():
        return marker.read_text().strip()
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=repo
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            cwd=repo,
        ).stdout.strip()
        return out.stdout.strip() + ("-dirty" if dirty else "")
    except OSError:
        return "unknown"


def row(name: str, **fields) -> dict:
    """A result row with the provenance every committed row carries."""
    return {
        "name": name,
        "device": device_name(),
        "commit": commit(),
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d"),
        "command": " ".join(["python", *sys.argv]),
        "jax": jax.__version__,
        # XLA_FLAGS change the compiled code (an A/B of flags reads them here); unset: no key.
        **({"xla_flags": os.environ["XLA_FLAGS"]} if os.environ.get("XLA_FLAGS") else {}),
        **fields,
    }


def load_config(name: str):
    """The TrainConfig of ``name``: a config, optionally followed by ':key=value,key=value'
    overrides (``baseline_modified:network.activation_dtype=bfloat16``)."""
    name, _, overrides = name.partition(":")
    return config.load([f"config={name}", *filter(None, overrides.split(","))])[0]


def train_fields(name: str, cfg) -> dict:
    """The training-config fields every train or update row starts with."""
    return dict(
        config=name,
        actor=cfg.network.actor,
        num_envs=cfg.env.num_envs,
        unroll=cfg.unroll_length,
        epochs=cfg.ppo.num_epochs,
        minibatches=cfg.ppo.num_minibatches,
        robot=a1.collision_set(cfg.env.robot),
    )


def emit(r: dict, path: str | None = None) -> None:
    line = json.dumps(r)
    print(line, flush=True)
    if path:
        with open(path, "a") as f:
            f.write(line + "\n")


def peak_memory_gb() -> float | None:
    stats = jax.devices()[0].memory_stats() or {}
    peak = stats.get("peak_bytes_in_use")
    return None if peak is None else peak / 2**30


def time_jitted(fn: Callable, *args, repeats: int = 1):
    """Times a jax.jit function whose outputs can be fed back as its arguments.

    The first call compiles; two more warm up, and more (up to five) while they still compile
    (a retrace shows in `retraced`), so that no timed call compiles; then `repeats` calls are
    timed. Returns (compile_s, seconds per timed call, retraced, outputs), compile_s being the
    first call's time less one timed call.
    """
    n = len(args)
    # Commit every input to the device the outputs live on: jit caches committed and
    # uncommitted arguments apart, so feeding outputs back would otherwise compile twice.
    args = jax.device_put(args, jax.devices()[0])
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    first_s = time.perf_counter() - t0
    for i in range(5):
        seen = fn._cache_size()
        out = jax.block_until_ready(fn(*out[:n]))
        if i >= 1 and fn._cache_size() == seen:
            break
    t0 = time.perf_counter()
    for _ in range(repeats):
        out = fn(*out[:n])
    jax.block_until_ready(out)
    per_call = (time.perf_counter() - t0) / repeats
    return max(first_s - per_call, 0.0), per_call, fn._cache_size() > 1, out
