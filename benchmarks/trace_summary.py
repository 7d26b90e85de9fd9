"""Where a traced jitted function's device time goes, by source line: a Perfetto trace of it
(jax.profiler.trace(..., create_perfetto_trace=True)) joined with its optimized HLO text.

Each kernel event is matched to its HLO instruction (the event's `hlo_op` argument, else its
name); the instruction's op_name metadata names the Flax module and primitive it came from.
Inside a CUDA graph (XLA's command buffers) `hlo_op` names the graph, so a fusion's kernel is
matched by its own name (`gemm_fusion_dot_60` is `gemm_fusion_dot.60`); a library kernel there
(cuBLAS, cutlass, cuDNN) names no instruction and is counted by its kernel family instead.
Prints JSON rows: the total with the device's busy and idle time over the traced span, the top
`--top` sources, the split by instruction kind (GEMM, fusion, ...) and the top instructions
with their shapes.

  python benchmarks/trace_summary.py perfetto_trace.json.gz update_hlo.txt.gz --top 25 \
      --device "gpu:NVIDIA H100 80GB HBM3 x1" --commit C   # the traced run's, not this machine's
"""

from __future__ import annotations

import argparse
import collections
import gzip
import json
import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import common  # noqa: E402


def _open(path: str):
    return gzip.open(path, "rt") if path.endswith(".gz") else open(path)


def parse_hlo(text: str) -> dict[str, dict]:
    """Instruction name -> {kind, shape, source}: kind is the custom-call target (a GEMM),
    'fusion:<kind>' or the opcode; source is the op_name metadata without its jit/while/
    closed_call boilerplate: the Flax module path and primitive ('_MLP/dense_0/dot_general')."""
    instrs = {}
    for m in re.finditer(r"^\s*(?:ROOT )?%?([\w.\-]+) = ([^\n]*)", text, re.M):
        name, line = m.groups()
        shape, rest = _split_shape(line)
        if "custom_call_target=" in rest:
            kind = re.search(r'custom_call_target="([^"]+)"', rest).group(1)
        elif rest.startswith("fusion("):
            km = re.search(r"kind=(\w+)", rest)
            kind = "fusion:" + (km.group(1) if km else "?")
        else:
            kind = rest.split("(", 1)[0]
        om = re.search(r'op_name="([^"]+)"', rest)
        instrs[name] = dict(kind=kind, shape=shape, source=_clean(om.group(1)) if om else "?")
    return instrs


def _split_shape(line: str) -> tuple[str, str]:
    """'f32[2]{0} add(...)' or '(f32[2], s32[]) while(...)' -> (shape, 'opcode(...)...')."""
    if not line.startswith("("):
        shape, _, rest = line.partition(" ")
        return shape, rest
    depth = 0
    for i, c in enumerate(line):
        depth += {"(": 1, ")": -1}.get(c, 0)
        if depth == 0:
            return "tuple", line[i + 1 :].lstrip()
    return "tuple", ""


_BOILERPLATE = re.compile(r"^(jit\([^)]*\)|while|body|cond|closed_call|checkpoint|remat)$")


def _clean(op_name: str) -> str:
    parts = [p for p in op_name.split(";")[0].split("/") if not _BOILERPLATE.match(p)]
    return "/".join(parts) or op_name


def summarize(trace_path: str, hlo_path: str, top: int) -> list[dict]:
    with _open(hlo_path) as f:
        instrs = parse_hlo(f.read())
    with _open(trace_path) as f:
        trace = json.load(f)
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    procs = {
        e["pid"]: e["args"]["name"]
        for e in events
        if e.get("ph") == "M" and e.get("name") == "process_name"
    }
    device_pids = {p for p, n in procs.items() if "/device:" in n}
    by_source, by_kind, by_instr = (collections.Counter() for _ in range(3))
    total = 0.0
    spans = []
    for e in events:
        if e.get("ph") != "X" or (device_pids and e.get("pid") not in device_pids):
            continue
        op = _instruction(e, instrs)
        if op is None and not device_pids:
            continue  # host-side or runtime events of a trace without device processes
        dur = float(e.get("dur", 0.0))
        spans.append((float(e["ts"]), float(e["ts"]) + dur))
        total += dur
        if op is None:
            family = _kernel_family(e["name"])
            by_source["(library kernel in a CUDA graph)"] += dur
            by_kind["library:" + family] += dur
            continue
        by_source[instrs[op]["source"]] += dur
        by_kind[instrs[op]["kind"]] += dur
        by_instr[op] += dur
    busy, span = _busy(spans)
    rows = [
        common.row(
            "trace_total",
            device_kernels_ms=round(total / 1e3, 3),
            device_busy_ms=round(busy / 1e3, 3),
            traced_span_ms=round(span / 1e3, 3),
            device_idle_share=round(1.0 - busy / max(span, 1e-9), 4),
        )
    ]
    for name, dur in by_source.most_common(top):
        rows.append(common.row("trace_by_source", source=name, **_share(dur, total)))
    for name, dur in by_kind.most_common(12):
        rows.append(common.row("trace_by_kind", kind=name, **_share(dur, total)))
    for name, dur in by_instr.most_common(top):
        rows.append(
            common.row(
                "trace_by_instruction", instruction=name, **instrs[name], **_share(dur, total)
            )
        )
    return rows


def _instruction(event: dict, instrs: dict) -> str | None:
    """The HLO instruction a device event ran, or None (a library kernel in a CUDA graph)."""
    name = event["name"]
    for candidate in (
        (event.get("args") or {}).get("hlo_op"),
        name,
        re.sub(r"_(\d+)$", r".\1", name),
    ):
        if candidate in instrs:
            return candidate
    return None


def _kernel_family(name: str) -> str:
    """'void cutlass::Kernel2<cutlass_80_tensorop_s1688gemm_256x128_...>(...)' -> 'cutlass
    s1688gemm'; 'sm90_xmma_gemm_f32f32_tf32f32_f32_nn_...' -> 'sm90_xmma_gemm_f32f32_tf32f32_f32'.
    """
    m = re.search(r"cutlass_\w*?_(s\w*?gemm|h\w*?gemm|bf16\w*?gemm)", name)
    if m:
        return "cutlass " + m.group(1)
    m = re.match(r"(sm\d+_xmma_\w+?)_(?:nn|nt|tn|tt)_", name)
    if m:
        return m.group(1)
    m = re.search(r"cudnn::[\w:]*?(\w+)_kernel", name)
    if m:
        return "cudnn " + m.group(1)
    return re.split(r"[<(]", name.removeprefix("void "), maxsplit=1)[0][:60]


def _busy(spans: list[tuple[float, float]]) -> tuple[float, float]:
    """(time with at least one kernel running, first start to last end) of [(start, end)]."""
    if not spans:
        return 0.0, 0.0
    spans.sort()
    busy, (start, end) = 0.0, spans[0]
    for a, b in spans[1:]:
        if a > end:
            busy, start, end = busy + end - start, a, b
        else:
            end = max(end, b)
    return busy + end - start, end - spans[0][0]


def _share(dur: float, total: float) -> dict:
    return dict(ms=round(dur / 1e3, 3), share=round(dur / max(total, 1e-9), 4))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("trace")
    p.add_argument("hlo")
    p.add_argument("--top", type=int, default=25)
    p.add_argument(
        "--device", default=None, help="the traced machine's device (rows name this one's)"
    )
    p.add_argument("--commit", default=None, help="the traced code's commit")
    p.add_argument("--note", default=None)
    p.add_argument("--out", default=None)
    args = p.parse_args()
    for r in summarize(args.trace, args.hlo, args.top):
        for key in ("device", "commit", "note"):
            if getattr(args, key):
                r[key] = getattr(args, key)
        common.emit(r, args.out)


if __name__ == "__main__":
    main()
