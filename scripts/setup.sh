#!/usr/bin/env bash
# Installs what clisar needs, idempotently: the OpenCL ICD loader, headers and the PoCL CPU
# driver (Debian/Ubuntu packages), then a project virtual environment in .venv holding the
# exact versions of requirements.lock (hash-checked; pyvkfft built for its OpenCL backend only)
# and clisar in editable mode. A second run only checks and returns within a second or two.
#
#   CLISAR_VENV=DIR        the environment to set up (default .venv)
#   CLISAR_DEPS=latest     the newest releases pyproject.toml's ranges allow instead of the lock
#                          (what `make test-latest` uses, in .venv-latest)
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${CLISAR_VENV:-$root/.venv}"
python="${PYTHON:-python3}"
system_packages=(ocl-icd-opencl-dev opencl-headers pocl-opencl-icd)

say() { echo "[clisar setup] $*" >&2; }

# --- 1. system OpenCL pieces -------------------------------------------------------------
missing=()
if command -v dpkg-query >/dev/null 2>&1; then
    for pkg in "${system_packages[@]}"; do
        status="$(dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null || true)"
        [[ "$status" == "install ok installed" ]] || missing+=("$pkg")
    done
    if ((${#missing[@]})); then
        if [[ "$(id -u)" == 0 ]] && command -v apt-get >/dev/null 2>&1; then
            say "installing ${missing[*]} (distribution packages)"
            export DEBIAN_FRONTEND=noninteractive
            apt-get update -qq
            apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
        else
            say "missing system packages: ${missing[*]}"
            say "install them as root:  sudo apt-get install ${missing[*]}"
            say "(the OpenCL ICD loader and headers, and PoCL, the CPU OpenCL driver;"
            say " a vendor GPU driver with its OpenCL ICD works in place of PoCL)"
            exit 1
        fi
    fi
elif [[ ! -f /usr/include/CL/cl.h && ! -f /usr/local/include/CL/cl.h && -z "${CPATH:-}" ]]; then
    say "no dpkg here: install an OpenCL ICD loader, the OpenCL headers (CL/cl.h) and an"
    say "OpenCL driver (PoCL for CPUs, or your GPU vendor's) with your package manager."
    exit 1
fi

# --- 2. project virtual environment --------------------------------------------------------
lock="$root/requirements.lock"
deps="${CLISAR_DEPS:-lock}"
[[ "$deps" == lock || "$deps" == latest ]] || { say "CLISAR_DEPS: expected 'lock' or 'latest', got '$deps'"; exit 2; }
stamp="$venv/.clisar-installed"
want="$(cat "$root/pyproject.toml" "$root/scripts/setup.sh" "$lock" | sha256sum | cut -d' ' -f1) $deps"
# (latest: every run asks the index again, so a release since the last run is tested)
if [[ "$deps" == lock && -f "$stamp" && "$(cat "$stamp")" == "$want" && -x "$venv/bin/python" ]]; then
    exit 0
fi
if [[ ! -x "$venv/bin/python" ]]; then
    say "creating the virtual environment $venv"
    "$python" -m venv "$venv"
fi
# the lock holds the versions for one Python (its "# lock-python:" line); another takes the ranges
lock_python="$(sed -n 's/^# lock-python: *//p' "$lock")"
venv_python="$("$venv/bin/python" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')"
if [[ "$deps" == lock && "$venv_python" != "$lock_python" ]]; then
    say "requirements.lock is for Python $lock_python, this is $venv_python: installing the newest releases"
    say "that pyproject.toml allows instead (run \`make lock\` with this Python to pin them)"
    deps=latest
fi
pip_install() {
    # VKFFT_BACKEND=opencl: pyvkfft's build would otherwise also try CUDA wherever nvcc exists.
    VKFFT_BACKEND=opencl "$venv/bin/python" -m pip install -q --disable-pip-version-check "$@" \
        2> >(grep -v "is ignored: it is neither a file nor a directory" >&2)
}
if [[ "$deps" == lock ]]; then
    say "installing the locked dependencies into $venv (pyvkfft builds for OpenCL; first time ~1-3 min)"
    pip_install --require-hashes -r "$lock"
    pip_install --no-deps -e "$root"
else
    say "installing clisar and the newest releases of its dependencies into $venv (~1-3 min)"
    pip_install --upgrade --upgrade-strategy eager -e "$root[all,test,bench]"
fi
"$venv/bin/python" - <<'PY'
import pyopencl as cl
try:
    platforms = cl.get_platforms()
except cl.Error as exc:  # no ICD registered at all
    raise SystemExit(f"[clisar setup] pyopencl finds no OpenCL platform ({exc}); install pocl-opencl-icd or a GPU driver's ICD")
print("[clisar setup] OpenCL platforms:", ", ".join(f"{p.name} ({p.version})" for p in platforms))
PY
echo "$want" > "$stamp"
