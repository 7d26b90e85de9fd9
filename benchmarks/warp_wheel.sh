#!/usr/bin/env bash
# Brings warp-lang (MuJoCo Warp's kernels, Playground 0.2.0's default engine) to the device machine,
# whose calls carry 64 MiB at most: downloads warp-lang==1.18.0 for Python 3.12, repacks it
# without warp/bin/warp-clang.so (Warp's CPU compiler, optional: Warp loads it only if present, and
# CUDA kernels compile with NVRTC), and splits it into .warp/part-* of at most 56 MiB beside
# .warp/MANIFEST (the wheel's name and sha256). Each device call carries one part and the manifest
# (carry [".device_commit", ".warp/MANIFEST", ".warp/part-ab"]); gpu_call.sh's warp phase keeps the
# parts in /tmp/warp_parts of the warm machine and, once all are there and the sum matches,
# installs the wheel and runs the warp rows. Usage: benchmarks/warp_wheel.sh (then ls .warp)
set -euo pipefail
root="$(git rev-parse --show-toplevel)"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
  --platform manylinux_2_28_x86_64 -d "$tmp" warp-lang==1.18.0 2>&1 | grep -v -i warning || true
wheel="$(ls "$tmp"/warp_lang-*.whl)"
python3 - "$wheel" "$tmp/out.whl" <<'PY'
import base64, csv, hashlib, io, sys, zipfile
src, dst = sys.argv[1:]
drop = "warp/bin/warp-clang.so"
with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED, compresslevel=9) as zout:
    record = next(n for n in zin.namelist() if n.endswith(".dist-info/RECORD"))
    for info in zin.infolist():
        if info.filename in (drop, record):
            continue
        zout.writestr(info, zin.read(info.filename))
    rows = [r for r in csv.reader(io.StringIO(zin.read(record).decode())) if r and r[0] != drop]
    out = io.StringIO()
    csv.writer(out, lineterminator="\n").writerows(rows)
    zout.writestr(record, out.getvalue())
PY
rm -rf "$root/.warp" && mkdir -p "$root/.warp"
name="$(basename "$wheel")"
(cd "$root/.warp" && split -b 56M "$tmp/out.whl" part- && echo "$name $(sha256sum "$tmp/out.whl" | cut -d' ' -f1)" > MANIFEST)
ls -la "$root/.warp"
