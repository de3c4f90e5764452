"""model/jit.py's disk caches: an edit in any file behind a compiled kernel is seen at once.

The case that once ran stale: the entry calls a helper in an unchanged file, which calls a
function from an edited file; numba keys the helper's cache on its own file only.
"""

import subprocess
import sys
import textwrap


def _write(folder, name, text):
    (folder / name).write_text(textwrap.dedent(text))


RUN = """
import sys
sys.path.insert(0, {folder!r})
from qpdrake.model import jit
import leaf, middle, top
f = jit.compiled(top.entry, helpers=(middle.helper, leaf.scale))
print(f(1.0))
"""


def _run(folder):
    out = subprocess.run([sys.executable, "-c", RUN.format(folder=str(folder))],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return float(out.stdout.strip().splitlines()[-1])


def test_an_edit_two_calls_down_is_not_served_from_a_stale_cache(tmp_path):
    _write(tmp_path, "leaf.py", """
        K = 2.0
        def scale(x):
            return K * x
        """)
    _write(tmp_path, "middle.py", """
        def helper(x):
            return scale(x) + 1.0
        """)
    _write(tmp_path, "top.py", """
        def entry(x):
            return helper(x) * 10.0
        """)
    assert _run(tmp_path) == 30.0
    assert list(tmp_path.glob("__pycache__/*.nbi"))           # cached on disk
    assert _run(tmp_path) == 30.0                             # served from the cache
    _write(tmp_path, "leaf.py", """
        K = 5.0
        def scale(x):
            return K * x
        """)
    assert _run(tmp_path) == 60.0                             # the edit, not the cache
