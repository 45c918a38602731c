# Set-up shared by scripts/test.sh and scripts/demo.sh; source it from the repository root.
# Creates .venv if missing, installs the project (pinned) into it, and makes sure
# Dr.Jit's LLVM backend works: Debian's libllvm19 through apt-get when it is missing
# and we are root, otherwise the exact command to run is printed.
set -euo pipefail

PYTHON_BIN=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    echo "setup: creating .venv with $($PYTHON_BIN --version)"
    "$PYTHON_BIN" -m venv .venv
fi
stamp=.venv/.thinlens-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ constraints.txt -nt "$stamp" ]; then
    echo "setup: installing thinlens and its pinned dependencies into .venv"
    if ! { .venv/bin/python -m pip install -q --upgrade pip &&
           .venv/bin/python -m pip install -q -c constraints.txt -e ".[dev,batch]"; } >.venv/pip.log 2>&1; then
        cat .venv/pip.log >&2
        echo "setup: pip install failed (log above, also in .venv/pip.log)" >&2
        exit 1
    fi
    touch "$stamp"
fi

llvm19() { ls /usr/lib/*/libLLVM.so.19* /usr/lib/*/libLLVM-19.so* 2>/dev/null | head -n 1; }

if ! .venv/bin/python scripts/check_backend.py; then
    if [ -z "$(llvm19)" ]; then
        if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
            echo "setup: installing libllvm19 (Debian) for Dr.Jit's LLVM backend"
            apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19 >/dev/null
        else
            echo "setup: Dr.Jit's LLVM backend needs LLVM >= 17. Run:  sudo apt-get install -y libllvm19" >&2
            exit 1
        fi
    fi
    if ! .venv/bin/python scripts/check_backend.py; then
        export DRJIT_LIBLLVM_PATH="$(llvm19)"
        echo "setup: retrying with DRJIT_LIBLLVM_PATH=$DRJIT_LIBLLVM_PATH"
        .venv/bin/python scripts/check_backend.py
    fi
fi
export THINLENS_SKIP_PROBE=1
export PYTHONUNBUFFERED=1
