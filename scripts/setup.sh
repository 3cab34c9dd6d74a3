#!/usr/bin/env bash
# Set up a virtual environment in .venv with iql_torch and its test tools.
#
# torch is installed first, pinned to the CPU build 2.13.0, so that resolving the
# package's own dependencies never pulls a multi-GB CUDA build. Set TORCH_INDEX_URL to
# your PyTorch CPU wheel index if plain `pip install torch==2.13.0` would give you a
# CUDA build on your machine; set TORCH_SPEC to install another torch instead.
#
# A second call is quick: it reinstalls the package only when pyproject.toml changed
# (or the venv was made for another checkout); FORCE_SETUP=1 reinstalls anyway.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
. .venv/bin/activate
stamp=.venv/.iql_torch-setup
want="$(pwd) $(sha256sum pyproject.toml | cut -d' ' -f1) ${TORCH_SPEC:-torch==2.13.0}"
if [ "${FORCE_SETUP:-0}" = "1" ] || [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ] \
   || ! python -c "import iql_torch, torch, pytest" >/dev/null 2>&1; then
  python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
  if ! python -c "import torch" >/dev/null 2>&1; then
    python -m pip install -q ${TORCH_INDEX_URL:+--index-url "$TORCH_INDEX_URL"} "${TORCH_SPEC:-torch==2.13.0}"
  fi
  python -m pip install -q -e ".[test]"
  echo "$want" > "$stamp"
fi
python - <<'PY'
import torch, torchrl, tensordict
print(f"iql_torch environment ready: torch {torch.__version__}, torchrl {torchrl.__version__}, "
      f"tensordict {tensordict.__version__}, CUDA {'yes' if torch.cuda.is_available() else 'no'}")
PY
