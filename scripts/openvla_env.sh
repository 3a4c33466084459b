#!/usr/bin/env bash
# The pinned environment for OpenVLA's remote code: .venv-openvla with the versions OpenVLA
# was released with (torch 2.13.0 installed first, so nothing pulls another build;
# transformers 4.40.1, tokenizers 0.19.1, timm 0.9.10), peft 0.10.0 (later peft releases
# import names transformers 4.40 lacks, e.g. EncoderDecoderCache), every other package
# pinned too; this project installed without its dependencies (they pin transformers>=5).
# Idempotent. It prints "openvla env ready" only after every import below succeeds, and
# exits 1 with a one-line reason otherwise. Serve from it and drive the model from the
# project's .venv:
#
#   .venv-openvla/bin/python -m grounder.vla.serve --vla openvla \
#       --arg checkpoint=openvla/openvla-7b --arg unnorm_key=bridge_orig --port 8000
#   # grounder side (.venv): any CLI with --vla remote --arg host=localhost --arg port=8000
#
# torchvision 0.28.0 is the release for torch 2.13.0. PyPI's build of it cannot load its
# compiled ops beside a CPU torch wheel; grounder.vla.openvla then stubs the two op schemas
# its import needs (OpenVLA calls neither), which the final check exercises.
set -euo pipefail
cd "$(dirname "$0")/.."

VENV="${OPENVLA_VENV:-.venv-openvla}"
TORCH="torch==2.13.0"
PINS=(
  "$TORCH" "torchvision==0.28.0" "transformers==4.40.1" "tokenizers==0.19.1" "timm==0.9.10"
  "peft==0.10.0" "accelerate==0.29.3" "safetensors==0.4.3" "sentencepiece==0.2.0"
  "huggingface-hub==0.23.4" "numpy==1.26.4"
  # what grounder.vla.serve imports, at the versions the project's .venv runs
  "websockets==17.4" "msgpack==1.2.4" "pillow==13.0.0"
)
if [ ! -x "$VENV/bin/python" ]; then
  python3 -m venv "$VENV"
fi
PY="$VENV/bin/python"
echo "installing the pinned OpenVLA environment into $VENV"
$PY -m pip install -q --disable-pip-version-check --upgrade pip
# torch first: the wheel in place before anything that depends on torch is resolved.
$PY -c "import torch" 2>/dev/null || $PY -m pip install -q "$TORCH"
$PY -m pip install -q "${PINS[@]}"
# The project itself without its dependency list (they pin transformers>=5).
$PY -m pip install -q --no-deps -e .

# The check: the pinned versions, and every import the served model needs.
if ! $PY - "${PINS[@]}" <<'PY'
import sys
from importlib import metadata

def fail(message: str) -> None:
    print(f"openvla env NOT ready: {message}", file=sys.stderr)
    sys.exit(1)

for pin in sys.argv[1:]:
    name, want = pin.split("==")
    have = metadata.version(name)
    if have.split("+")[0] != want:  # a local label (+cpu, +cu130) is the same release
        fail(f"{name} {have} is installed, {want} is pinned; rerun this script")
try:
    import torch, transformers, tokenizers  # noqa: E401
    from grounder.vla.openvla import check_timm, import_peft

    timm_version = check_timm()  # torchvision (stubbed if its ops cannot load) and timm
    import_peft()  # PeftModel, for adapter=
    import grounder.vla.serve  # noqa: F401 — the server imports with these versions
except Exception as err:  # noqa: BLE001 — one line, the reason
    fail(f"{type(err).__name__}: {' '.join(str(err).split())}")
print("torch", torch.__version__, "transformers", transformers.__version__, "tokenizers",
      tokenizers.__version__, "timm", timm_version, "peft", metadata.version("peft"))
PY
then
  exit 1
fi
echo "openvla env ready: $VENV/bin/python"
