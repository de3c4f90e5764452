#!/usr/bin/env bash
# Create .venv (Python 3.12, as .python-version says), install the Debian packages the
# project uses when they are missing and this can (scripts/install_system_tools.sh: as root
# with apt-get; otherwise it says what is missing and carries on), and install qpdrake with
# its test extras. Safe to run again: it reinstalls only when pyproject.toml changed, and
# does not retry a system package whose install failed.
set -euo pipefail
cd "$(dirname "$0")/.."

find_python() {
    local want
    want="$(cat .python-version)"
    if command -v pyenv >/dev/null 2>&1; then
        local root
        root="$(pyenv root)"
        for d in "$root"/versions/"$want"*; do
            if [ -x "$d/bin/python" ]; then echo "$d/bin/python"; return; fi
        done
    fi
    for c in "python$want" python3; do
        if command -v "$c" >/dev/null 2>&1 && "$c" -c "import sys; sys.exit(sys.version_info[:2] != tuple(map(int, '$want'.split('.'))))"; then
            command -v "$c"; return
        fi
    done
    echo "error: Python $want not found (install it, e.g. 'pyenv install $want')" >&2
    exit 1
}

if [ ! -x .venv/bin/python ]; then
    PY="$(find_python)"
    echo "creating .venv with $PY" >&2
    "$PY" -m venv .venv
fi
bash scripts/install_system_tools.sh .venv/.system-tools-tried
stamp=".venv/.qpdrake-installed"
want_stamp="$(sha256sum pyproject.toml | cut -d' ' -f1)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want_stamp" ]; then
    echo "installing qpdrake and its dependencies into .venv (first run takes a minute)" >&2
    .venv/bin/python -m pip install --quiet --upgrade pip
    .venv/bin/python -m pip install --quiet -e ".[test]"
    echo "$want_stamp" > "$stamp"
fi
