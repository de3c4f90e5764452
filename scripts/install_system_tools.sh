#!/usr/bin/env bash
# The Debian packages qpdrake uses from outside Python, installed when missing:
#   graphviz  `dot` draws the block diagram (diagram.svg); without it the runs write
#             diagram.dot and say so, and the diagram_tour notebook test skips its figure
#   chromium  a headless browser for the 3-D replay's test (tests/test_replay_browser.py,
#             skipped without it)
# It installs them with apt-get when run as root, and otherwise (not root, no apt-get, the
# install failed) says on stderr what is missing and why, and carries on: it always exits 0.
# Usage: install_system_tools.sh [STAMP]. With STAMP (scripts/bootstrap.sh passes one in
# .venv) a package whose install failed is not tried again while STAMP lists it, so later
# runs are instant; delete STAMP to retry. With everything present it returns at once.
set -uo pipefail

stamp="${1:-}"
# package:command:what the command is for:what happens without it
tools=("graphviz:dot:draws the block diagram:diagrams stay diagram.dot and the notebook test skips its figure"
       "chromium:chromium:headless browser for the replay test:tests/test_replay_browser.py is skipped")

missing=()
for entry in "${tools[@]}"; do
    IFS=: read -r pkg cmd _ <<<"$entry"
    command -v "$cmd" >/dev/null 2>&1 || missing+=("$pkg")
done
[ "${#missing[@]}" -eq 0 ] && exit 0

field() {        # field PACKAGE N: the Nth field (1 package, 2 command, 3 use, 4 without) of its entry
    local entry
    for entry in "${tools[@]}"; do
        [ "${entry%%:*}" = "$1" ] && { cut -d: -f"$2" <<<"$entry"; return; }
    done
}
describe() { local p; for p in "$@"; do echo -n "$p ('$(field "$p" 2)': $(field "$p" 3)); "; done; }
say() { echo "system packages: $*" >&2; }
without() {      # the closing line whenever something stays missing
    local p
    for p in "$@"; do say "carrying on without $p: $(field "$p" 4)"; done
}

if ! command -v apt-get >/dev/null 2>&1; then
    say "missing $(describe "${missing[@]}")no apt-get here to install them"
    without "${missing[@]}"
    exit 0
fi
if [ "$(id -u)" != 0 ]; then
    say "missing $(describe "${missing[@]}")not root, so not installing them" \
        "(run 'sudo apt-get install ${missing[*]}')"
    without "${missing[@]}"
    exit 0
fi

todo=() given_up=()
for pkg in "${missing[@]}"; do
    if [ -n "$stamp" ] && [ -f "$stamp" ] && grep -qx "$pkg" "$stamp"; then
        given_up+=("$pkg")
    else
        todo+=("$pkg")
    fi
done
if [ "${#given_up[@]}" -gt 0 ]; then
    say "missing $(describe "${given_up[@]}")installing failed before (delete $stamp to retry)"
fi

failed=()
# apt-get runs with no terminal at all: in a session of its own (setsid), stdin from
# /dev/null, dpkg without its progress pty. Run as root from an interactive terminal, a
# `timeout` child sits in a background process group of that terminal, and the first time
# apt-get or dpkg touched it (a terminal mode, a prompt) the kernel stopped it (SIGTTOU),
# for good and without a word. While it works, a line every 30 s (QPDRAKE_APT_HEARTBEAT_S)
# says it still is; Ctrl-C stops it too, though it is in a session of its own.
heartbeat_s="${QPDRAKE_APT_HEARTBEAT_S:-30}"
job=""
trap '[ -n "$job" ] && kill -TERM "$job" 2>/dev/null; exit 130' INT TERM
detached() {     # detached LIMIT_S LOG CMD...: CMD off every terminal, its output to LOG
    local limit="$1" log="$2" pid waited=0
    shift 2
    if command -v setsid >/dev/null 2>&1; then
        DEBIAN_FRONTEND=noninteractive setsid -w timeout "$limit" "$@" </dev/null >"$log" 2>&1 &
    else
        DEBIAN_FRONTEND=noninteractive timeout --foreground "$limit" "$@" </dev/null >"$log" 2>&1 &
    fi
    pid=$!
    job=$pid         # timeout itself (setsid execs it), which passes a TERM on to apt-get
    while kill -0 "$pid" 2>/dev/null; do
        sleep 1
        waited=$((waited + 1))
        if [ $((waited % heartbeat_s)) -eq 0 ]; then say "still running apt-get ${*: -1} (${waited} s)"; fi
    done
    wait "$pid"
    local status=$?
    job=""
    return "$status"
}
if [ "${#todo[@]}" -gt 0 ]; then
    log="$(mktemp)"
    trap 'rm -f "$log"' EXIT
    apt_opts=(-qq -o DPkg::Lock::Timeout=600 -o Acquire::Retries=2 -o Acquire::http::Timeout=60
              -o Dpkg::Use-Pty=0)
    say "installing ${todo[*]} with apt-get (once; a minute or two)"
    if ! detached 900 "$log" apt-get "${apt_opts[@]}" update; then
        say "apt-get update failed, so ${todo[*]} not installed; its last words:"
        tail -n 5 "$log" | sed 's/^/    /' >&2
        failed=("${todo[@]}")
    else
        # One package at a time, so one that cannot be had does not stop the others.
        for pkg in "${todo[@]}"; do
            if detached 1800 "$log" apt-get "${apt_opts[@]}" install -y --no-install-recommends \
                   "$pkg" && command -v "$(field "$pkg" 2)" >/dev/null 2>&1; then
                say "installed $pkg ('$(field "$pkg" 2)': $(field "$pkg" 3))"
            else
                say "could not install $pkg; apt-get's last words:"
                tail -n 5 "$log" | sed 's/^/    /' >&2
                failed+=("$pkg")
            fi
        done
    fi
    if [ -n "$stamp" ] && [ "${#failed[@]}" -gt 0 ]; then
        mkdir -p "$(dirname "$stamp")" && printf '%s\n' "${failed[@]}" >>"$stamp"
    fi
fi
if [ "$((${#given_up[@]} + ${#failed[@]}))" -gt 0 ]; then
    without "${given_up[@]}" "${failed[@]}"
fi
exit 0
