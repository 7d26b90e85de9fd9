"""trace_summary on a hand-made trace and HLO: CUDA-graph kernels, library kernels, idle time."""

import json

from benchmarks import trace_summary

_OPS = (
    "%gemm_fusion_dot.60 = f32[8,753,512]{2,1,0} fusion(%a, %b), kind=kCustom, calls=%c, "
    'metadata={op_name="jit(f)/while/body/transpose(jvp(_MLP))/dense_0/transpose"}',
    "%loop_select_fusion = f32[4,512]{1,0} fusion(%a), kind=kLoop, calls=%d, "
    'metadata={op_name="jit(f)/jvp(_Actor)/backbone/select_n"}',
)
_HLO = "ENTRY %main {\n" + "\n".join("  " + op for op in _OPS) + "\n}\n"


def _kernel(name, ts, dur, hlo_op=None):
    args = {"hlo_op": hlo_op} if hlo_op else {}
    return {"ph": "X", "pid": 1, "tid": 1, "name": name, "ts": ts, "dur": dur, "args": args}


def test_summary_matches_graph_kernels_and_counts_idle_time(tmp_path):
    events = [
        {"ph": "M", "pid": 1, "name": "process_name", "args": {"name": "/device:GPU:0"}},
        {"ph": "M", "pid": 2, "name": "process_name", "args": {"name": "/host:CPU"}},
        {"ph": "X", "pid": 2, "tid": 1, "name": "while.1", "ts": 0, "dur": 100, "args": {}},
        # In a CUDA graph hlo_op names the graph: the fusion is found by its kernel's name.
        _kernel("gemm_fusion_dot_60", 0, 30, hlo_op="command_buffer_246"),
        _kernel("loop_select_fusion", 20, 20, hlo_op="loop_select_fusion"),  # overlaps
        _kernel("void cutlass::Kernel2<cutlass_80_tensorop_s1688gemm_256x128_nn>(x)", 60, 40),
    ]
    trace, hlo = tmp_path / "t.json", tmp_path / "h.txt"
    trace.write_text(json.dumps({"traceEvents": events}))
    hlo.write_text(_HLO)
    rows = trace_summary.summarize(str(trace), str(hlo), top=5)
    total = rows[0]
    assert total["device_kernels_ms"] == 0.09  # 30 + 20 + 40 us; the host event is left out
    assert total["device_busy_ms"] == 0.08  # [0, 40] and [60, 100]
    assert total["traced_span_ms"] == 0.1
    assert total["device_idle_share"] == 0.2
    kinds = {r["kind"]: r["ms"] for r in rows if r["name"] == "trace_by_kind"}
    assert kinds == {
        "fusion:kCustom": 0.03,
        "fusion:kLoop": 0.02,
        "library:cutlass s1688gemm": 0.04,
    }
    sources = {r["source"]: r["ms"] for r in rows if r["name"] == "trace_by_source"}
    assert sources["transpose(jvp(_MLP))/dense_0/transpose"] == 0.03
    assert sources["(library kernel in a CUDA graph)"] == 0.04
    instrs = [r for r in rows if r["name"] == "trace_by_instruction"]
    assert instrs[0]["instruction"] == "gemm_fusion_dot.60"
    assert instrs[0]["shape"] == "f32[8,753,512]{2,1,0}"


def test_kernel_family_names():
    family = trace_summary._kernel_family
    assert family("sm90_xmma_gemm_f32f32_tf32f32_f32_nn_n_tilesize128x128x32_w") == (
        "sm90_xmma_gemm_f32f32_tf32f32_f32"
    )
    assert family("void cudnn::engines_precompiled::convertTensor_kernel<float>(float)") == (
        "cudnn convertTensor"
    )
    assert family("memcpy32_post") == "memcpy32_post"
