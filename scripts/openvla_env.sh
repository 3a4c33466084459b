#!/usr/bin/env bash
# The pinned environment for OpenVLA's remote code: .venv-openvla with the versions OpenVLA
# was released with (FACTS §4): torch 2.13.0 (installed first, so nothing pulls another
# build), transformers 4.40.1, tokenizers 0.19.1, timm 0.9.10; this project installed
# without its dependencies (they pin transformers>=5) plus what grounder.vla.serve needs.
# Idempotent. Serve from it and drive the model from the project's .venv:
#
#   .venv-openvla/bin/python -m grounder.vla.serve --vla openvla \
#       --arg checkpoint=openvla/openvla-7b --arg unnorm_key=bridge_orig --port 8000
#   # grounder side (.venv): any CLI with --vla remote --arg host=localhost --arg port=8000
#
# Caveat: timm imports torchvision, and PyPI's torchvision does not import beside the CPU
# torch wheel (FACTS §7); the final check says so if that is the case on this machine.
set -euo pipefail
cd "$(dirname "$0")/.."

VENV="${OPENVLA_VENV:-.venv-openvla}"
if [ ! -x "$VENV/bin/python" ]; then
  python3 -m venv "$VENV"
fi
PY="$VENV/bin/python"
echo "installing the pinned OpenVLA environment into $VENV"
$PY -m pip install -q --disable-pip-version-check --upgrade pip
# torch first: the CPU wheel must be in place before anything depends on torch.
$PY -c "import torch" 2>/dev/null || $PY -m pip install -q torch==2.13.0
$PY -m pip install -q "torch==2.13.0" "transformers==4.40.1" "tokenizers==0.19.1" "timm==0.9.10" \
  safetensors sentencepiece accelerate peft
# The project itself without its dependency list, and the few packages serve.py imports.
$PY -m pip install -q --no-deps -e .
$PY -m pip install -q websockets msgpack numpy pillow

$PY - <<'PY'
import torch, transformers, tokenizers
print("torch", torch.__version__, "transformers", transformers.__version__,
      "tokenizers", tokenizers.__version__)
try:
    import timm
    print("timm", timm.__version__)
except Exception as err:  # torchvision beside a CPU torch wheel
    print(f"WARNING: timm does not import ({type(err).__name__}: {err}); OpenVLA's vision "
          "towers need it")
import grounder.vla.serve  # noqa: F401  (the server imports with these versions)
print("openvla env ready:", __import__("sys").executable)
PY
