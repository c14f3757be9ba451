#!/usr/bin/env bash
# `make test-gpu-sim`: the GPU code paths on a simulated GPU. Installs Oclgrind (Debian/Ubuntu
# package `oclgrind`) where it is missing, as scripts/setup.sh installs PoCL; writes a private
# OpenCL vendors folder (the system's .icd files plus one naming Oclgrind's ICD library) under
# the virtual environment; then, for the test process only, points OCL_ICD_VENDORS at it, turns
# on Oclgrind's API, data-race and uninitialised-value checks (with no cap on reports) and runs
# the gpu_sim tests (tests/test_gpu_sim.py), which fail on any Oclgrind error report.
#
#   CLISAR_VENV=DIR            the environment (default .venv); extra arguments go to pytest
#   CLISAR_GPU_SIM_VENDORS=DIR the private vendors folder (default DIR/oclgrind-vendors)
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${CLISAR_VENV:-$root/.venv}"
say() { echo "[clisar test-gpu-sim] $*" >&2; }

# --- 1. Oclgrind --------------------------------------------------------------------------
icd_lib=""
find_icd() {
    for p in /usr/lib/oclgrind/liboclgrind-rt-icd.so /usr/lib/*/oclgrind/liboclgrind-rt-icd.so \
             /usr/local/lib/liboclgrind-rt-icd.so /usr/lib/liboclgrind-rt-icd.so; do
        [[ -f "$p" ]] && { icd_lib="$p"; return 0; }
    done
    return 1
}
if ! find_icd; then
    if [[ "$(id -u)" == 0 ]] && command -v apt-get >/dev/null 2>&1; then
        say "installing oclgrind (distribution package)"
        export DEBIAN_FRONTEND=noninteractive
        apt-get update -qq
        apt-get install -y -qq --no-install-recommends oclgrind >/dev/null
        find_icd || { say "oclgrind installed but liboclgrind-rt-icd.so not found"; exit 1; }
    else
        say "Oclgrind is missing; install it as root:  sudo apt-get install oclgrind"
        exit 1
    fi
fi

# --- 2. a private vendors folder: the system's drivers (PoCL, to compare with) plus Oclgrind --
vendors="${CLISAR_GPU_SIM_VENDORS:-$venv/oclgrind-vendors}"
mkdir -p "$vendors"
rm -f "$vendors"/*.icd
for f in /etc/OpenCL/vendors/*.icd; do
    [[ -f "$f" ]] && cp "$f" "$vendors/"
done
echo "$icd_lib" > "$vendors/oclgrind.icd"

# --- 3. the tests, with the checks on ---------------------------------------------------------
export OCL_ICD_VENDORS="$vendors"
# (memory checks are always on in Oclgrind.) Three false reports of the simulator are worked
# around in the test process, each for Oclgrind only (tests/oclgrind_harness.py), and one
# compiler artefact is set aside by the report parser (tests/test_gpu_sim.py).
export OCLGRIND_CHECK_API=1 OCLGRIND_DATA_RACES=1 OCLGRIND_UNINITIALIZED=1 OCLGRIND_MAX_ERRORS=100000000
export CLISAR_GPU_SIM=1
unset CLISAR_DEVICE PYOPENCL_TEST
cd "$root"
exec "$venv/bin/python" -m pytest -q -p no:cacheprovider -m gpu_sim tests/test_gpu_sim.py "$@"
