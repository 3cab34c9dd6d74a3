#!/usr/bin/env bash
# The GPU benchmarks in one command (estimated 4-5 minutes on one H100; never run in the sessions
# that wrote it, see docs/performance.md):
#
#   benchmarks/gpu.sh OUT_DIR
#
# 1. check_device.py: the torch loop on the GPU (sync_every=8 and 1, and blocks of 8 recorded
#    as a CUDA graph) gives exactly the CPU's Q-tables, metrics and greedy paths on a small
#    mixed batch; GridWorldEnv steps equal too;
# 2. throughput.py on the GPU: the fused torch loop, eager sync-free blocks (sync8) and CUDA
#    graphs (cuda-graph), CQL at B = 2^10 .. 2^20, SARSA and IQL up to 2^18; the TorchRL env
#    and pipeline rows up to 2^18; the plain Python baseline;
# 3. OUT_DIR gets check.{txt,json}, throughput_*.{txt,json}, throughput.json (all records
#    merged), nvidia-smi.txt and summary.txt.
#
# Environment: PYTHON (default .venv/bin/python if present, else python), DEVICE (default
# cuda), SMOKE=1 (tiny sizes; with DEVICE=cpu it tests this script on a CPU: 146 s on a 2-core
# shared VM with other jobs running, mostly Python start-ups and the plain-Python baseline),
# COMPILE=1 (also check and time capture="compile", torch.compile with inductor and CUDA
# graphs, CQL at B = 2^20 only: compiling takes minutes, beyond the 5-minute budget).
set -euo pipefail

OUT=${1:?usage: benchmarks/gpu.sh OUT_DIR}
HERE=$(cd "$(dirname "$0")" && pwd)
ROOT=$(dirname "$HERE")
if [[ -z "${PYTHON:-}" ]]; then
  if [[ -x "$ROOT/.venv/bin/python" ]]; then PYTHON="$ROOT/.venv/bin/python"; else PYTHON=python; fi
fi
DEVICE=${DEVICE:-cuda}
mkdir -p "$OUT"
cd "$ROOT"

if [[ "${SMOKE:-0}" == 1 ]]; then
  CQL_B=64,1024; OTHER_B=64; RL_B=64; REPEATS=1; TARGET=0.05; CHECK=(--batch 16 --episodes 5); BIG_B=1024
else
  CQL_B=1024,16384,65536,262144,1048576; OTHER_B=1024,16384,65536,262144; RL_B=1024,65536,262144
  REPEATS=3; TARGET=0.5; CHECK=(); BIG_B=1048576
fi
if [[ "$DEVICE" == cuda* ]]; then MODES=sync8,cuda-graph; CAPTURE=cuda-graph; else MODES=sync8; CAPTURE=; fi
if [[ "${COMPILE:-0}" == 1 ]]; then CAPTURE=${CAPTURE:+$CAPTURE,}compile; fi

start=$(date +%s)
{ nvidia-smi || echo "nvidia-smi not available"; } > "$OUT/nvidia-smi.txt" 2>&1
"$PYTHON" -c "import torch, sys; d = torch.device('$DEVICE'); \
assert d.type != 'cuda' or torch.cuda.is_available(), 'CUDA not available'; \
print('torch', torch.__version__, 'device', d, torch.cuda.get_device_name(0) if d.type == 'cuda' else '')" \
  | tee "$OUT/summary.txt"

echo "== 1. device results equal the CPU's" | tee -a "$OUT/summary.txt"
status=0
"$PYTHON" benchmarks/check_device.py --device "$DEVICE" --json "$OUT/check.json" "${CHECK[@]}" \
  ${CAPTURE:+--capture "$CAPTURE"} \
  | tee "$OUT/check.txt" || status=$?
cat "$OUT/check.txt" >> "$OUT/summary.txt"

echo "== 2. throughput on $DEVICE" | tee -a "$OUT/summary.txt"
common=(--device "$DEVICE" --repeats "$REPEATS" --target "$TARGET")
"$PYTHON" benchmarks/throughput.py "${common[@]}" --sections plain,torch --algos cql --batches "$CQL_B" \
  --torch-modes "$MODES" --json "$OUT/throughput_cql.json" | tee "$OUT/throughput_cql.txt"
"$PYTHON" benchmarks/throughput.py "${common[@]}" --sections plain,torch --algos sarsa,iql --batches "$OTHER_B" \
  --torch-modes "$MODES" --json "$OUT/throughput_sarsa_iql.json" | tee "$OUT/throughput_sarsa_iql.txt"
parts=(throughput_cql.json throughput_sarsa_iql.json throughput_torchrl.json)
if [[ "${COMPILE:-0}" == 1 ]]; then
  "$PYTHON" benchmarks/throughput.py --device "$DEVICE" --repeats 1 --target "$TARGET" --sections torch --algos cql \
    --batches "$BIG_B" --torch-modes compile --json "$OUT/throughput_compile.json" | tee "$OUT/throughput_compile.txt"
  parts+=(throughput_compile.json)
fi
"$PYTHON" benchmarks/throughput.py "${common[@]}" --sections torchrl --algos cql --batches "$RL_B" \
  --json "$OUT/throughput_torchrl.json" | tee "$OUT/throughput_torchrl.txt"

"$PYTHON" - "$OUT" "${parts[@]}" <<'EOF' | tee -a "$OUT/summary.txt"
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
parts = [json.loads((out / f).read_text()) for f in sys.argv[2:]]
records = [r for p in parts for r in p["records"]]
base = {r["algo"]: r["env_steps_per_s"] for r in records if r["section"] == "plain"}
for r in records:  # ratios against the plain loop (the TorchRL env rows: against plain CQL)
    ref = base.get(r["algo"], base.get("cql") if r["algo"] == "random" else None)
    if ref and "ratio_vs_baseline" not in r:
        r["ratio_vs_baseline"] = r["env_steps_per_s"] / ref
merged = {"machine": parts[0]["machine"], "map": parts[0]["map"], "records": records,
          "check": json.loads((out / "check.json").read_text())}
(out / "throughput.json").write_text(json.dumps(merged, indent=1))
print(f"{'algo':6} {'driver':22} {'B':>8} {'env-steps/s':>14} {'x plain':>8} {'peak MB':>9}")
for r in records:
    if r["section"] in ("torch", "torchrl"):
        print(f"{r['algo'][:6]:6} {r['driver'][:22]:22} {r['batch']:8d} {r['env_steps_per_s'] / 1e6:11.2f} M/s "
              f"{r.get('ratio_vs_baseline', float('nan')):8.1f} {r['peak_mem_mb']:9.0f}")
EOF
echo "== done in $(( $(date +%s) - start )) s; results in $OUT (device check exit status $status)" \
  | tee -a "$OUT/summary.txt"
exit "$status"
