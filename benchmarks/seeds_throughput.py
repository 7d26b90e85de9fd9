"""Training throughput and memory of N seeds x E envs (num_seeds=N) against one seed of N x E.

Each (config, layout) runs in a process of its own, so that its peak memory is its own: the
training chunk of `--iterations` scanned iterations is compiled ahead of time (its compiled
memory: arguments + temporaries + outputs not aliased to the donated carry), run twice to warm
up and once timed. A layout that does not fit gives a row with the error (``oom``). Each row has
env steps/s over all seeds and, after a config's first layout, the ratio to that layout's.

  python benchmarks/seeds_throughput.py --configs baseline_modified moe_dense \
      --layouts 1x8192 4x2048 16x2048 --out benchmarks/results/seeds_throughput.jsonl
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks import common  # noqa: E402
from envs import parkour_env  # noqa: E402
from mjx_parkour.train import train_step  # noqa: E402


def parse_layout(layout: str) -> tuple[int, int]:
    """'4x2048' -> (4 seeds, 2048 envs each)."""
    seeds, _, envs = layout.partition("x")
    if not (seeds.isdigit() and envs.isdigit()):
        raise ValueError(f"a layout is SEEDSxENVS, e.g. 4x2048, got {layout!r}")
    return int(seeds), int(envs)


def _config(name: str, num_seeds: int, num_envs: int, iterations: int, rows: int, cols: int):
    cfg = common.load_config(name)
    terrain = dataclasses.replace(cfg.env.terrain, num_rows=rows, num_cols=cols)
    return dataclasses.replace(
        cfg,
        num_seeds=num_seeds,
        env=dataclasses.replace(cfg.env, num_envs=num_envs, terrain=terrain),
        iterations_per_chunk=iterations,
        num_iterations=iterations,
        checkpoint_every=iterations,
    )


def one_row(name: str, layout: str, iterations: int, rows: int, cols: int) -> dict:
    """The row of one layout, in this process."""
    num_seeds, num_envs = parse_layout(layout)
    cfg = _config(name, num_seeds, num_envs, iterations, rows, cols)
    env = parkour_env.ParkourEnv(cfg.env)
    networks = train_step.make_networks(cfg)
    carry = jax.device_put(train_step.init_carry(env, networks, cfg), jax.devices()[0])
    t0 = time.perf_counter()
    compiled = train_step.make_train_chunk(env, networks, cfg).lower(carry).compile()
    compile_s = time.perf_counter() - t0
    mem = compiled.memory_analysis()
    program = mem.argument_size_in_bytes + mem.temp_size_in_bytes
    program += mem.output_size_in_bytes - mem.alias_size_in_bytes
    for _ in range(2):
        carry, out = compiled(carry)
    jax.block_until_ready((carry, out))
    t0 = time.perf_counter()
    carry, out = jax.block_until_ready(compiled(carry))
    per_call = time.perf_counter() - t0
    losses = [np.asarray(v) for k, v in out.means.items() if k.startswith("loss/")]
    stats = jax.devices()[0].memory_stats() or {}
    limit = stats.get("bytes_limit")
    return common.row(
        "a1_parkour_train_seeds",
        **common.train_fields(name, cfg),
        num_seeds=num_seeds,
        layout=layout,
        total_envs=num_seeds * num_envs,
        iterations=iterations,
        env_steps_per_s=round(num_seeds * iterations * cfg.batch_size / per_call),
        iteration_s=round(per_call / iterations, 4),
        compile_s=round(compile_s, 2),
        peak_mem_gb=common.peak_memory_gb(),
        program_mem_gb=round(program / 2**30, 3),
        device_limit_gb=None if limit is None else round(limit / 2**30, 2),
        finite_losses=all(bool(np.all(np.isfinite(v))) for v in losses),
    )


def _in_subprocess(name: str, layout: str, args: argparse.Namespace) -> dict:
    command = [
        sys.executable,
        __file__,
        "--one",
        name,
        layout,
        "--iterations",
        str(args.iterations),
    ]
    command += ["--rows", str(args.rows), "--cols", str(args.cols)]
    out = subprocess.run(command, capture_output=True, text=True, timeout=args.timeout_s)
    lines = [line for line in out.stdout.splitlines() if line.startswith("{")]
    if out.returncode == 0 and lines:
        return json.loads(lines[-1])
    num_seeds, num_envs = parse_layout(layout)
    error = [line for line in out.stderr.splitlines() if line.strip()][-3:]
    return common.row(
        "a1_parkour_train_seeds",
        config=name,
        num_seeds=num_seeds,
        num_envs=num_envs,
        layout=layout,
        total_envs=num_seeds * num_envs,
        error=" | ".join(error) or f"exit status {out.returncode}",
        oom="RESOURCE_EXHAUSTED" in out.stderr or "out of memory" in out.stderr.lower(),
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--configs", nargs="+", default=["baseline_modified", "moe_dense"])
    p.add_argument("--layouts", nargs="+", default=["1x8192", "4x2048"], help="SEEDSxENVS")
    p.add_argument("--iterations", type=int, default=2)
    p.add_argument("--rows", type=int, default=10)
    p.add_argument("--cols", type=int, default=40)
    p.add_argument("--timeout-s", type=float, default=300.0, help="per layout")
    p.add_argument("--one", nargs=2, metavar=("CONFIG", "LAYOUT"), help=argparse.SUPPRESS)
    p.add_argument("--out", default=None)
    args = p.parse_args()
    if args.one:
        print(json.dumps(one_row(*args.one, args.iterations, args.rows, args.cols)), flush=True)
        return
    first: dict[str, tuple[str, int]] = {}  # config -> its first layout that ran
    # Layout by layout, so that a time limit cuts the last layouts of every config alike.
    for layout in args.layouts:
        for name in args.configs:
            row = _in_subprocess(name, layout, args)
            row["command"] = " ".join(["python", *sys.argv])  # this call's, not the child's
            sps = row.get("env_steps_per_s")
            if sps and name in first:
                row[f"vs_{first[name][0]}"] = round(sps / first[name][1], 3)
            elif sps:
                first[name] = (layout, sps)
            common.emit(row, args.out)


if __name__ == "__main__":
    main()
