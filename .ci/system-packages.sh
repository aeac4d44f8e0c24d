#!/usr/bin/env bash
# System packages the project needs on Debian, installed when set-up runs as root:
# python3-venv (the virtual environment), xvfb and libgl1-mesa-dri (headless MaterialX
# GLSL renders), glslang-tools (compiling generated GLSL), libllvm19 (Mitsuba's LLVM
# variants; Debian 12 has it in bookworm's updates), gcc (the STAF fit's compiled Eq. 6
# kernels are built with the package), chromium (the lookdev page's tests, headless).
set -euo pipefail
need=()
python3 -c 'import venv, ensurepip' 2>/dev/null || need+=(python3-venv)
command -v Xvfb >/dev/null || need+=(xvfb)
command -v glslangValidator >/dev/null || need+=(glslang-tools)
dpkg -s libgl1-mesa-dri >/dev/null 2>&1 || need+=(libgl1-mesa-dri)
dpkg -s libllvm19 >/dev/null 2>&1 || need+=(libllvm19)
command -v gcc >/dev/null || need+=(gcc)
command -v chromium >/dev/null || need+=(chromium)
if [ "${#need[@]}" -gt 0 ]; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}"
fi
