"""scripts/install_system_tools.sh as a first run meets it: root, an interactive terminal.

The script is run with a pseudo-terminal as its controlling terminal and its stdin, stdout
and stderr, as in a fresh container's shell, and with a PATH on which Graphviz and
Chromium are missing and ``apt-get`` is a fake. The fake touches the terminal the way
dpkg and debconf do (it sets a terminal mode, which stops a process of a background
process group with SIGTTOU), takes its time, and then "installs" the package by putting
its command on the PATH. Run as a background job of that terminal, as the script once ran
it under ``timeout``, it stops for good; the script must finish, say what it did, and say
that it is still working while it waits.
"""

import os
import pathlib
import pty
import select
import shutil
import signal
import subprocess
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "install_system_tools.sh"

# What the fake apt-get does: log its arguments and whether it has a terminal, touch the
# terminal (stty sets a mode: SIGTTOU in a background process group), wait, install.
FAKE_APT = r"""#!/bin/bash
echo "pid $$ args $*" >> "$FAKE_LOG"
if { : </dev/tty; } 2>/dev/null || [ -t 0 ]; then echo "terminal yes" >> "$FAKE_LOG"; else echo "terminal no" >> "$FAKE_LOG"; fi
stty -echo </dev/tty 2>/dev/null
stty -echo 2>/dev/null
sleep "$FAKE_SECONDS"
case "$*" in
  *install*graphviz*) printf '#!/bin/sh\n' > "$FAKE_BIN/dot"; chmod +x "$FAKE_BIN/dot" ;;
  *install*chromium*) printf '#!/bin/sh\n' > "$FAKE_BIN/chromium"; chmod +x "$FAKE_BIN/chromium" ;;
esac
echo "done $*" >> "$FAKE_LOG"
"""
HIDDEN = {"dot", "chromium", "chromium-browser", "apt-get", "id"}


def _path_without_the_tools(tmp_path):
    """A PATH of one folder: every command of today's PATH but the hidden ones (symlinks),
    the fake apt-get, and an ``id`` that says root (so the test also runs as a user)."""
    bin_ = tmp_path / "bin"
    bin_.mkdir()
    for folder in os.environ["PATH"].split(os.pathsep):
        if not os.path.isdir(folder):
            continue
        for name in os.listdir(folder):
            target = os.path.join(folder, name)
            if name in HIDDEN or (bin_ / name).exists() or not os.access(target, os.X_OK):
                continue
            (bin_ / name).symlink_to(target)
    (bin_ / "apt-get").write_text(FAKE_APT)
    (bin_ / "id").write_text("#!/bin/sh\necho 0\n")
    for name in ("apt-get", "id"):
        (bin_ / name).chmod(0o755)
    return bin_


def _run_on_a_terminal(argv, env, timeout_s):
    """(exit status or None if it was still running at ``timeout_s``, everything it wrote):
    ``argv`` with a new pseudo-terminal as its controlling terminal and all three streams
    (util-linux's ``setsid --ctty`` makes the terminal on its stdin the session's)."""
    master, slave = pty.openpty()
    child = subprocess.Popen([shutil.which("setsid"), "--ctty", *argv], stdin=slave,
                             stdout=slave, stderr=slave, env=env, close_fds=True)
    os.close(slave)
    out, end, status = b"", time.monotonic() + timeout_s, None
    try:
        while True:
            ready, _, _ = select.select([master], [], [], max(0.0, end - time.monotonic()))
            if not ready:
                break                               # the time is up
            try:
                chunk = os.read(master, 4096)
            except OSError:                         # EIO: every writer has gone
                chunk = b""
            if not chunk:
                status = child.wait(timeout=10)
                break
            out += chunk
    finally:
        if status is None:                          # still there: stop it and its group
            os.killpg(child.pid, signal.SIGKILL)
            child.wait()
        os.close(master)
    return status, out.decode(errors="replace")


def test_installs_from_an_interactive_root_terminal_without_stopping(tmp_path):
    bin_ = _path_without_the_tools(tmp_path)
    log = tmp_path / "apt.log"
    env = dict(PATH=str(bin_), HOME=str(tmp_path), TERM="xterm", FAKE_LOG=str(log),
               FAKE_BIN=str(bin_), FAKE_SECONDS="1.5", QPDRAKE_APT_HEARTBEAT_S="1")
    stamp = tmp_path / "stamp"
    try:
        status, out = _run_on_a_terminal([str(bin_ / "bash"), str(SCRIPT), str(stamp)], env,
                                         timeout_s=30)
    finally:
        # Whatever the script left behind (a fake stopped by SIGTTOU under the old script).
        for line in log.read_text().splitlines() if log.exists() else []:
            if line.startswith("pid "):
                try:
                    os.kill(int(line.split()[1]), signal.SIGKILL)
                except ProcessLookupError:
                    pass
    calls = log.read_text() if log.exists() else ""
    assert status == 0, f"still running after 30 s (stopped on the terminal?):\n{out}\n{calls}"
    # apt-get ran three times (update, then each package), never with a terminal, and each
    # run finished.
    assert calls.count("args ") == 3 and calls.count("done ") == 3, calls
    assert "terminal yes" not in calls, calls
    assert "Dpkg::Use-Pty=0" in calls and "install -y --no-install-recommends graphviz" in calls
    # It said what it did, and that it was still at it while apt-get took its time.
    assert "installing graphviz chromium with apt-get" in out, out
    assert "still running apt-get graphviz" in out and "still running apt-get chromium" in out
    assert "installed graphviz ('dot'" in out and "installed chromium ('chromium'" in out, out
    assert not stamp.exists()                      # nothing failed, nothing to skip later
    # Everything is there now: a second run returns at once and says nothing.
    status, out = _run_on_a_terminal([str(bin_ / "bash"), str(SCRIPT), str(stamp)], env, 20)
    assert status == 0 and out.strip() == "", out
