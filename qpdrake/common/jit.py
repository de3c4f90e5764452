"""One function source, two scalar types: the helpers behind every compiled kernel.

The kernels (kernel.py, pid_kernel.py, stepper.py, poses.py, control/ground_kernel.py) are
plain Python scalar loops. ``compiled`` hands them to numba for float64 arrays, with the
helpers they call compiled alongside; ``python`` re-creates them as plain Python with the
math functions taken from pydrake.math, so AutoDiffXd flows through the same code.

numba's disk cache (``cache=True``: nothing compiles on a second start) is keyed on the
file of the function compiled only, yet a compiled function holds the code of everything it
calls. So every compiled copy of a kernel (its entry and each helper) is dropped before it
loads whenever any file behind the kernel changed: the entry's, its helpers', and the
``sources`` it names. A stale copy of an edited equation can never run.

Every kernel called from Python is compiled for one explicit ``signature`` when it is first
asked for (its module's ``compiled()``, which the systems call in their constructors), with
compilation then disabled: a realtime loop never compiles, or loads from disk, in a frame.
Left to numba, the first call with a new mix of array flags (a read-only view of a Drake
buffer where the warm-up passed a writable array) compiled silently, for up to 2 s, in the
middle of a flight started from a fresh install, and the pose watchdog landed it.
"""

import functools
import hashlib
import json
import math
import sys
import types
from pathlib import Path


def _rebind(functions, names, wrap):
    """Each function re-created on the namespace ``names`` (so its callees are looked up
    there, among each other), passed through ``wrap``; returns them in order."""
    out = []
    for f in functions:
        g = wrap(types.FunctionType(f.__code__, names, f.__name__))
        names[f.__name__] = g
        out.append(g)
    return out


# The argument kinds of ``signature``: float64 arrays C-contiguous throughout; inputs read-only
# (numba converts a writable array to it, so a caller may pass either, copy-free).
_KINDS = {
    "ro": ("Array", "float64", 1, True),     # an input vector
    "rw": ("Array", "float64", 1, False),    # an output or scratch vector
    "ro2": ("Array", "float64", 2, True),    # an input matrix
    "flags": ("Array", "boolean", 1, True),  # an input vector of bools
    "i8": "int64", "f8": "float64", "b1": "boolean", "void": "none",
}


def signature(returns, args):
    """The numba signature ``returns(args)`` written in the kinds above, e.g.
    ``signature("b1", "ro ro i8 rw")``: returns a bool of (input vector, input vector,
    int, output vector)."""
    from numba import types as nt

    def kind(name):
        k = _KINDS[name]
        if isinstance(k, str):
            return getattr(nt, k)
        _, dtype, ndim, readonly = k
        return nt.Array(getattr(nt, dtype), ndim, "C", readonly=readonly)

    return kind(returns)(*(kind(a) for a in args.split()))


def compiled(entry, helpers=(), sources=(), signature=None):
    """``entry`` compiled by numba (cache on disk, numpy's error model: 1/0 gives inf as it
    does for AutoDiffXd), calling numba-compiled copies of ``helpers`` (functions, in any
    order); ``sources``: other files whose code ends up in the compiled entry.

    ``signature`` (from ``signature()``): compiled now, for those types only. Every entry
    called from Python passes one (module docstring); helpers need none, they compile
    inside their entry."""
    import numba
    names = dict(entry.__globals__)
    for h in helpers:
        names.update({k: v for k, v in h.__globals__.items() if k not in names})
    jit = functools.partial(numba.njit, cache=True, error_model="numpy")
    compiled_helpers = _rebind(helpers, names, jit)
    dispatcher = jit(types.FunctionType(entry.__code__, names, entry.__name__))
    # Every compiled copy here (the helpers too: a helper's cache holds the code of what it
    # calls, from other files) is flushed when any file behind this kernel changed.
    files = sorted({entry.__code__.co_filename, *sources,
                    *(h.__code__.co_filename for h in helpers)})
    for d in (*compiled_helpers, dispatcher):
        _drop_stale_cache(d, files, tag=entry.__name__)
    _DISPATCHERS.extend((*compiled_helpers, dispatcher))
    if signature is not None:
        from numba.core import event
        with event.install_listener("numba:compile", _notice()):
            dispatcher.compile(signature)
        dispatcher.disable_compile()    # no caller can trigger a second, silent compilation
    return dispatcher


# Said on stderr before the first kernel of a process that is not on disk compiles: the
# first start of an install (or after an edit) compiles for about half a minute, silently
# before, which looked like a hang to a person waiting for `qpdrake fly`'s first frame.
COMPILING_NOTICE = ("qpdrake: compiling its numba kernels (the first start after an install or "
                    "an edit; about 30 s, then cached on disk)")


@functools.cache
def _notice():
    """The numba listener that says COMPILING_NOTICE once per process (not for a load from
    the disk cache: numba announces real compilations only)."""
    from numba.core import event

    class Notice(event.Listener):
        said = False

        def on_start(self, _event):
            if not self.said:
                self.said = True
                print(COMPILING_NOTICE, file=sys.stderr, flush=True)

        def on_end(self, _event):
            pass

    return Notice()


# Every dispatcher ``compiled`` made in this process (entries and helpers).
_DISPATCHERS = []


def compilations():
    """How many machine-code versions numba holds for the kernels of this process (compiled
    or loaded from its disk cache): a realtime loop reads it before and after its flight,
    and any difference is a compilation that happened in a frame."""
    return sum(len(d.signatures) for d in _DISPATCHERS)


def _drop_stale_cache(dispatcher, files, tag):
    """Flush the dispatcher's disk cache unless every kernel that left code in it saw its
    files unchanged since (a stamp per kernel ``tag``: its files and their digest).

    A helper shared by two kernels (``rotation`` in eom and eom_hybrid, pid in the stepper)
    has one cache on disk for both. The second kernel's first look must not flush what the
    first has just saved, or every second start of a fresh install compiles six kernels
    again (5 s before a flight): a kernel new to the cache flushes it only if some other
    kernel's stamp is stale, or there is no stamp at all."""
    cache = getattr(dispatcher, "_cache", None)
    if cache is None or not hasattr(cache, "flush"):
        return
    folder = Path(cache.cache_path)
    name = dispatcher.py_func.__name__
    try:
        stamps = {p: _stamp_fresh(p) for p in folder.glob(f"{name}.*.sources")}
        mine = folder / f"{name}.{tag}.sources"
        if mine in stamps and stamps[mine] and all(stamps.values()):
            return
        if not stamps or not all(stamps.values()):
            cache.flush()
            for p in stamps:
                p.unlink()
        folder.mkdir(parents=True, exist_ok=True)
        mine.write_text(json.dumps(dict(files=files, digest=_digest(files))))
    except OSError:
        cache.flush()       # a read-only install: recompile rather than trust the cache


def _digest(files):
    return hashlib.sha256(b"".join(Path(f).read_bytes() for f in files)).hexdigest()


def _stamp_fresh(path):
    """Whether the files a stamp names still hold what they held when it was written."""
    try:
        stamp = json.loads(path.read_text())
        return stamp["digest"] == _digest(stamp["files"])
    except (OSError, ValueError, KeyError, TypeError):
        return False        # unreadable, of an older format, or a file gone


def python(entry, helpers=()):
    """``entry`` (and the ``helpers`` it calls) as plain Python for AutoDiffXd object
    arrays: sqrt, atan2, sin, cos, asin from pydrake.math, ceil taken on the value (a
    constant shift, so gradients pass)."""
    import pydrake.math as dm

    def value_ceil(a):
        return math.ceil(a.value() if hasattr(a, "value") else a)

    names = {**entry.__globals__, "sqrt": dm.sqrt, "atan2": dm.atan2, "sin": dm.sin,
             "cos": dm.cos, "asin": dm.asin, "ceil": value_ceil}
    for h in helpers:
        names.update({k: v for k, v in h.__globals__.items() if k not in names})
    _rebind(helpers, names, lambda f: f)
    return types.FunctionType(entry.__code__, names, entry.__name__ + "_python")
