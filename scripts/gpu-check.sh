#!/usr/bin/env bash
# Runs clisar's OpenCL tests and echo benchmark on an offline NVIDIA GPU machine that has
# Python, CUDA and numpy/scipy but no pyopencl: wheels are carried in .whl/ (downloaded on a
# machine with network access, see docs/gpu.md), installed into /tmp/site, and NVIDIA's
# OpenCL driver is registered through a private ICD folder. Logs and results go to $OUT
# (default ./gpu-out).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
out="${OUT:-$root/gpu-out}"
mkdir -p "$out"
cd "$root"
python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl/*.whl 2>&1 | tail -3
export PYTHONPATH="/tmp/site:$root"
lib="$(ldconfig -p | awk '/libnvidia-opencl.so.1/{print $NF; exit}')"
[[ -n "$lib" ]] || lib="$(find / -name 'libnvidia-opencl.so.1' 2>/dev/null | head -1)"
[[ -n "$lib" ]] || { echo "libnvidia-opencl.so.1 not found" >&2; exit 1; }
mkdir -p /tmp/icd && echo "$lib" > /tmp/icd/nvidia.icd && export OCL_ICD_VENDORS=/tmp/icd
if ls .whl/pyvkfft-*.tar.gz >/dev/null 2>&1; then
    CPATH=/usr/local/cuda/include LIBRARY_PATH=/usr/local/cuda/lib64 VKFFT_BACKEND=opencl \
        python3 -m pip install -q --no-index --no-deps --no-build-isolation --target /tmp/site .whl/pyvkfft-*.tar.gz \
        > "$out/pyvkfft-build.log" 2>&1 || echo "pyvkfft build failed (see $out/pyvkfft-build.log)"
fi
python3 -m clisar devices | tee "$out/devices.txt"
CLISAR_DEVICE="${CLISAR_DEVICE:-nvidia}" python3 -m pytest -q -x tests 2>&1 | tee "$out/tests.log" | tail -5
CLISAR_DEVICE="${CLISAR_DEVICE:-nvidia}" python3 bench/echo.py --repeats 3 2>&1 | tee "$out/bench-echo.log" | tail -40
cp -r bench/results "$out/" 2>/dev/null || true
