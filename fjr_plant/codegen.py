"""Generated C for CasADi functions, called without per-call allocation.

Every hot-path function of fjr (one plant control period, the whole three-step law)
is a CasADi graph built once at start-up. This module turns such a graph into C with
CasADi's code generator, compiles it with the system C compiler into a shared
library cached by the hash of its source, and calls it through ctypes with argument
and result buffers allocated once. A call then costs a few microseconds and
allocates nothing.

Where no C compiler is available (or ``FJR_CODEGEN=0``), the same interface falls
back to CasADi's own virtual machine: slower, identical results.

Conventions: every input and output of a compiled function is a dense column
vector (matrices are passed flattened, column-major, as CasADi stores them).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as cs
import numpy as np

__all__ = ["CompiledFunction", "compile_function", "cache_dir"]

_CFLAGS = ("-O2", "-fPIC", "-shared", "-fno-math-errno")


def cache_dir() -> Path:
    """Folder for compiled libraries: ``$FJR_CACHE_DIR`` or ``~/.cache/fjr``."""
    d = Path(os.environ.get("FJR_CACHE_DIR", Path.home() / ".cache" / "fjr"))
    d.mkdir(parents=True, exist_ok=True)
    return d


def _compiler() -> str | None:
    if os.environ.get("FJR_CODEGEN", "1") == "0":
        return None
    for cc in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if cc and shutil.which(cc):
            return cc
    return None


class CompiledFunction:
    """A CasADi function with fixed dense input/output buffers.

    Fill ``inputs[i][:]`` (or pass arrays to :meth:`__call__`), call, read
    ``outputs[j]``. The output arrays are reused by every call: copy them if you
    keep them.
    """

    def __init__(self, f: cs.Function, lib_path: Path | None):
        self.function = f
        self.name = f.name()
        self.n_in = f.n_in()
        self.n_out = f.n_out()
        for i in range(self.n_in):
            if not f.sparsity_in(i).is_dense():
                raise ValueError(f"{self.name}: input {f.name_in(i)} must be dense")
        for j in range(self.n_out):
            if not f.sparsity_out(j).is_dense():
                raise ValueError(f"{self.name}: output {f.name_out(j)} must be dense")
        self.inputs = [np.zeros(f.nnz_in(i)) for i in range(self.n_in)]
        self.outputs = [np.zeros(f.nnz_out(j)) for j in range(self.n_out)]
        self.compiled = lib_path is not None
        self.lib_path = lib_path
        if self.compiled:
            self._lib = ctypes.CDLL(str(lib_path))
            sz_arg = ctypes.c_longlong()
            sz_res = ctypes.c_longlong()
            sz_iw = ctypes.c_longlong()
            sz_w = ctypes.c_longlong()
            work = getattr(self._lib, self.name + "_work")
            work.restype = ctypes.c_int
            work(ctypes.byref(sz_arg), ctypes.byref(sz_res), ctypes.byref(sz_iw), ctypes.byref(sz_w))
            self._iw = np.zeros(max(sz_iw.value, 1), dtype=np.int64)
            self._w = np.zeros(max(sz_w.value, 1))
            self._arg = (ctypes.c_void_p * max(sz_arg.value, self.n_in))()
            self._res = (ctypes.c_void_p * max(sz_res.value, self.n_out))()
            for i, buf in enumerate(self.inputs):
                self._arg[i] = buf.ctypes.data
            for j, buf in enumerate(self.outputs):
                self._res[j] = buf.ctypes.data
            fn = getattr(self._lib, self.name)
            fn.restype = ctypes.c_int
            fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
            self._fn = fn
            self._argp = ctypes.cast(self._arg, ctypes.c_void_p)
            self._resp = ctypes.cast(self._res, ctypes.c_void_p)
            self._iwp = self._iw.ctypes.data
            self._wp = self._w.ctypes.data

    def eval(self) -> list[np.ndarray]:
        """Evaluate on the current contents of :attr:`inputs`."""
        if self.compiled:
            if self._fn(self._argp, self._resp, self._iwp, self._wp, 0) != 0:
                raise RuntimeError(f"{self.name}: generated code returned an error")
        else:
            out = self.function.call([cs.DM(b) for b in self.inputs])
            for j, o in enumerate(out):
                self.outputs[j][:] = np.asarray(o).ravel(order="F")
        return self.outputs

    def __call__(self, *args) -> list[np.ndarray]:
        for buf, a in zip(self.inputs, args):
            buf[:] = np.ravel(a, order="F")
        return self.eval()


def compile_function(f: cs.Function, *, compiled: bool | None = None) -> CompiledFunction:
    """Generate C for ``f``, compile it (cached by source hash) and wrap it.

    ``compiled=False`` forces CasADi's virtual machine; ``None`` compiles when a C
    compiler is available.
    """
    cc = _compiler()
    if compiled is False or cc is None:
        if compiled:
            raise RuntimeError("no C compiler found for code generation")
        return CompiledFunction(f, None)
    cg = cs.CodeGenerator(f.name() + ".c", {"casadi_int": "long long", "with_header": False})
    cg.add(f)
    src = cg.dump()
    digest = hashlib.sha256((src + " ".join(_CFLAGS) + cc).encode()).hexdigest()[:16]
    lib = cache_dir() / f"{f.name()}_{digest}.so"
    if not lib.exists():
        with tempfile.TemporaryDirectory(dir=cache_dir()) as tmp:
            c_path = Path(tmp) / (f.name() + ".c")
            c_path.write_text(src)
            tmp_lib = Path(tmp) / lib.name
            proc = subprocess.run([cc, *_CFLAGS, str(c_path), "-o", str(tmp_lib), "-lm"],
                                  capture_output=True, text=True)
            if proc.returncode != 0:
                raise RuntimeError(f"compiling {f.name()} failed:\n{proc.stderr[-2000:]}")
            os.replace(tmp_lib, lib)  # atomic: concurrent processes never see half a file
    return CompiledFunction(f, lib)
