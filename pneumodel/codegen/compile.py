"""C generation, compilation with the system compiler, and an on-disk cache of the results.

Three explicit steps (generate -> build -> load). Artifacts live in a per-user cache directory
(``PNEUMODEL_CACHE_DIR`` overrides it) under a key hashed from the model fingerprint, the
function name, the casadi version, the compiler identity and the flags; they are written to a
temporary name and moved into place with :func:`os.replace`, so a crashed or concurrent build
never leaves a half-written library under the final name. Without a working compiler the
uncompiled casadi function (the casadi VM) is returned with a warning.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import casadi as ca
import platformdirs

#: -O3 for speed; -fno-math-errno lets gcc treat libm calls as pure (no errno is read here).
#: No -ffast-math: it would let the compiler assume NaN never occurs, and NaN detection matters.
CFLAGS: tuple[str, ...] = ("-O3", "-fno-math-errno", "-fPIC", "-shared")


class CompilerUnavailable(RuntimeError):
    """No working C compiler, or compilation failed."""


@dataclass(frozen=True)
class BuildResult:
    """A loaded function, where it came from (``"cache"``, ``"compiled"`` or ``"vm"``) and
    which generator wrote its C (``"casadi"``, or a :class:`GeneratedSource`'s name)."""

    function: ca.Function
    origin: str
    path: Path | None = None
    generator: str = "casadi"


@dataclass(frozen=True)
class GeneratedSource:
    """C source of a function from a generator other than casadi's (same name, signature
    and external-function API): its ``generator`` name, the ``fingerprint`` of the
    generator's code (part of the cache key) and ``text()``, called on a cache miss only."""

    generator: str
    fingerprint: str
    text: Callable[[], str]


def cache_dir() -> Path:
    """Directory for compiled artifacts (created on demand)."""
    root = os.environ.get("PNEUMODEL_CACHE_DIR") or platformdirs.user_cache_dir("pneumodel")
    path = Path(root) / "compiled"
    path.mkdir(parents=True, exist_ok=True)
    return path


@cache
def compiler() -> tuple[str, str] | None:
    """(path, version line) of the C compiler (``$CC``, else gcc, else cc), or None."""
    for name in filter(None, (os.environ.get("CC"), "gcc", "cc")):
        path = shutil.which(name)
        if path is None:
            continue
        try:
            out = subprocess.run([path, "--version"], capture_output=True, text=True, timeout=30)
        except (OSError, subprocess.SubprocessError):
            continue
        if out.returncode == 0:
            return path, out.stdout.splitlines()[0].strip()
    return None


def cache_key(function_name: str, fingerprint: str) -> str:
    """Hash of model fingerprint, function name, casadi version, compiler identity and flags."""
    cc = compiler()
    ident = "\n".join(
        [fingerprint, function_name, ca.__version__, cc[1] if cc else "none", " ".join(CFLAGS)]
    )
    return hashlib.sha256(ident.encode()).hexdigest()[:20]


def generate_c(function: ca.Function, directory: Path) -> Path:
    """Write the C source of ``function`` into ``directory``; return its path."""
    name = function.name()  # mapaccum may rename: always ask the function
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": False, "verbose": False})
    gen.add(function)
    gen.generate(str(directory) + os.sep)
    return directory / f"{name}.c"


def compile_shared(source: Path, target: Path) -> None:
    """Compile ``source`` to the shared library ``target`` (atomically)."""
    cc = compiler()
    if cc is None:
        raise CompilerUnavailable("no C compiler found (tried $CC, gcc, cc)")
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    cmd = [cc[0], *CFLAGS, str(source), "-o", str(tmp), "-lm"]
    # The compiler's own temporary files go beside the source (a folder that is removed on
    # every exit path), not into the system temp folder.
    env = {**os.environ, "TMPDIR": str(source.parent)}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env)
    try:
        _, stderr = proc.communicate()
    except BaseException:  # Ctrl-C, SIGTERM: stop gcc (it removes its files), then clean up
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        tmp.unlink(missing_ok=True)
        raise
    if proc.returncode != 0:
        tmp.unlink(missing_ok=True)
        raise CompilerUnavailable(f"{' '.join(cmd)} failed: {stderr.strip()[:500]}")
    os.replace(tmp, target)


def build(function: ca.Function, fingerprint: str, compiled: bool = True,
          announce: Callable[[str], None] | None = None,
          source: GeneratedSource | None = None) -> BuildResult:
    """Load ``function`` compiled from the cache, compiling it on a miss.

    Parameters
    ----------
    function : the casadi function to compile.
    fingerprint : hash of everything that determines its code (see ``model_fingerprint``).
    compiled : False returns the casadi VM function directly.
    announce : called with "compiling NAME ..." before a compilation (not on a cache hit); it
        may return a context manager that is held while the compiler runs.
    source : C from another generator (the branch-aware loop of
        :mod:`pneumodel.codegen.c_loop`), cached under a key that adds the generator's
        fingerprint. If its ``text()`` raises, casadi's C is used (with a warning) and cached
        under the plain key, so a library is always labelled with the generator that wrote it.
    """
    if not compiled:
        return BuildResult(function, "vm", generator="vm")
    name = function.name()
    text = None
    try:
        directory = cache_dir()
        if source is not None:
            own = f"{fingerprint}-{source.generator}-{source.fingerprint}"
            target = directory / f"{name}-{cache_key(name, own)}.so"
            if target.exists():
                return BuildResult(ca.external(name, str(target)), "cache", target,
                                   source.generator)
            text = _generated_text(function, source)
        if text is None:
            target = directory / f"{name}-{cache_key(name, fingerprint)}.so"
        if not target.exists() and not os.access(directory, os.W_OK):
            raise PermissionError(f"cache folder {directory} is not writable")
    except OSError as exc:
        # A cache that cannot be written is no reason to fail: the VM runs the same model.
        warnings.warn(f"cannot use the compiled-code cache ({exc}); using the (slower) casadi "
                      f"VM instead (set PNEUMODEL_CACHE_DIR to a writable folder)",
                      RuntimeWarning, stacklevel=2)
        return BuildResult(function, "vm", generator="vm")
    generator = "casadi" if text is None else source.generator
    if target.exists():
        return BuildResult(ca.external(name, str(target)), "cache", target, generator)
    # announce may return a context manager (a spinner) that stays open while gcc runs.
    status = announce(f"compiling {name} (once; cached in {target.parent})") if announce else None
    try:
        with status or nullcontext(), \
                tempfile.TemporaryDirectory(prefix="pneumodel-cg-") as tmp:
            if text is None:
                c_file = generate_c(function, Path(tmp))
            else:
                c_file = Path(tmp) / f"{name}.c"
                c_file.write_text(text)
            compile_shared(c_file, target)
    except (CompilerUnavailable, OSError) as exc:
        warnings.warn(
            f"compiling {name} failed; using the (slower) casadi VM instead: {exc}",
            RuntimeWarning,
            stacklevel=2,
        )
        return BuildResult(function, "vm", generator="vm")
    return BuildResult(ca.external(name, str(target)), "compiled", target, generator)


def _generated_text(function: ca.Function, source: GeneratedSource) -> str | None:
    """``source.text()``, or None (with a warning) if the generator cannot print it."""
    try:
        return source.text()
    except (ValueError, KeyError, TypeError) as exc:
        warnings.warn(f"{source.generator} code for {function.name()} unavailable ({exc}); "
                      f"using casadi's generated C", RuntimeWarning, stacklevel=3)
        return None


class NativeCaller:
    """Call a compiled casadi function through its C API with numpy buffers, without copies.

    casadi's Python call converts every output through a DM (a Python list of floats), which
    costs more than the simulation itself for 16 x 10 000 records. The generated C exposes
    ``int name(const double** arg, double** res, casadi_int* iw, double* w, int mem)`` and
    ``name_work(...)``; this class calls it with ctypes on preallocated arrays. Inputs and
    outputs are dense, column-major (Fortran order), as casadi stores them.
    """

    def __init__(self, function: ca.Function, path: Path) -> None:
        import ctypes

        import numpy as np

        self._np = np
        lib = ctypes.CDLL(str(path))
        name = function.name()
        self._fn = getattr(lib, name)
        int_t = ctypes.c_longlong  # casadi_int is long long in casadi's generated code
        sizes = [int_t() for _ in range(4)]
        getattr(lib, f"{name}_work")(*[ctypes.byref(s) for s in sizes])
        sz_arg, sz_res, sz_iw, sz_w = (s.value for s in sizes)
        self._iw = np.zeros(max(sz_iw, 1), dtype=np.int64)
        self._w = np.zeros(max(sz_w, 1))
        self._in_shapes = [function.size_in(i) for i in range(function.n_in())]
        self._outs = [np.zeros(function.size_out(i), order="F") for i in range(function.n_out())]
        dptr = ctypes.POINTER(ctypes.c_double)
        self._arg = (dptr * max(sz_arg, function.n_in()))()
        self._res = (dptr * max(sz_res, function.n_out()))()
        for i, out in enumerate(self._outs):
            self._res[i] = out.ctypes.data_as(dptr)
        self._dptr = dptr
        self._fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                             ctypes.c_int]
        self._fn.restype = ctypes.c_int
        self._keep: list = []

    def __call__(self, *inputs):
        """Evaluate; returns the output arrays (reused between calls: copy to keep them)."""
        np = self._np
        self._keep = []
        for i, (value, shape) in enumerate(zip(inputs, self._in_shapes)):
            arr = np.asfortranarray(np.asarray(value, dtype=float).reshape(shape, order="F"))
            self._keep.append(arr)
            self._arg[i] = arr.ctypes.data_as(self._dptr)
        status = self._fn(self._arg, self._res, self._iw.ctypes.data, self._w.ctypes.data, 0)
        if status != 0:
            raise RuntimeError(f"compiled function returned status {status}")
        return self._outs
