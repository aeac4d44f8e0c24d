#!/usr/bin/env bash
# System packages the project needs on Debian, installed when set-up runs as root.
# The STAF engine needs only Python's venv module; later stages add xvfb,
# libgl1-mesa-dri (MaterialX GLSL renders) and libllvm19 (Mitsuba LLVM variants).
set -euo pipefail
need=()
python3 -c 'import venv, ensurepip' 2>/dev/null || need+=(python3-venv)
if [ "${#need[@]}" -gt 0 ]; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}"
fi
