"""CasADi functions compiled to machine code once, and cached on disk across runs.

A function on a hot path (the planner's whole SQP solver, the plant's right-hand side, the
controllers' control-affine form) is generated as C by CasADi, compiled by the system C compiler
into a shared library and loaded back as an external ``casadi.Function`` with the same inputs and
outputs. Evaluating it then runs no CasADi virtual machine and no plugin machinery: the solver's
step is a few hundred microseconds of straight C (docs/bench.md has the numbers).

The library lives in ``<cache>/compiled/<name>-<key>.so`` (``sphere_track.cache.cache_dir``:
``$SPHERE_TRACK_CACHE`` or the user's cache dir). The key hashes everything the code derives from:
the caller's description of the model and settings, the source of the modules that build it
(``sources``), CasADi's version, the compiler's flags and the machine's type (``machine``).
Generating and compiling happens once per key, under a file lock, so the workers of a sweep wait
for one compile instead of racing.

When a library is not in the cache yet, ``$SPHERE_TRACK_COMPILE`` says what happens:

* ``background`` (the default): the C code is generated now (a fraction of a second) and compiled
  by a detached compiler process, while this run evaluates the function through CasADi's
  interpreter; the next run finds the library. A first run is never held up by the compiler
  (~15 s for the planner's solver), and nothing differs but speed: the compiled and interpreted
  functions give the same numbers (tests/test_compiled.py);
* ``wait``: compile now and use the library in this run (what the bench's own measurements do,
  ``bench.runner.compiled_first``, so that none times the interpreter as the compiled path);
* ``off``: never compile; evaluate through the interpreter.

The same cache and policy build Python extensions of our own (``load_extension``, ``Extension``),
compiled once per Python ABI against Python's headers: the plant's right-hand side as a C
callable for SciPy's DOPRI5 (``plant/rhs_shim.py``) and the planner's fused warm step called from
C (``planners/step_call.py``).

One library serves every holder in a process (a planner, a plant, ...) through its own memory
slot, up to ``SLOTS`` at once; holders beyond that get the interpreter. Evaluations of one
library are not meant to run from several threads at once (the compiled solver's exit status is
kept per library).

Fallback: with no C compiler (``$CC``, else ``cc``/``gcc`` on PATH) or a failed compile, ``load``
returns None once with a warning naming the reason, and the caller evaluates the same function
through CasADi's interpreter: the same numbers, only slower. A background compile that failed
leaves ``<name>-<key>.failed`` (the compiler's output) and is not retried; one whose compiler was
killed by a signal, or found the disk full, leaves nothing, and the next run tries again.

Nothing here deletes an old key's library: ``sphere-track cache --prune`` does
(sphere_track.cache_prune). So that it can tell what is in use, a process that loads a library
marks it used and holds it shared for as long as it lives (``sphere_track.cache.hold``: one
``open``, ``flock`` and ``futimens`` per library per process; past a quarter of its open-files
limit, ``cache.max_holds``, it only marks them).
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
import time
import warnings
import weakref
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

from sphere_track.cache import cache_dir, file_lock, hold, key_of, release

if TYPE_CHECKING:
    import casadi as ca
    import numpy as np

log = logging.getLogger(__name__)

# -O2: ~15% faster than -O1 on the solver. CasADi's generated code keeps one memory slot per
# evaluation buffer checked out at a time, CASADI_MAX_NUM_THREADS of them (default 1): a process
# holding several planners or plants of the same library (the bench, a test, a Gymnasium
# vector env) needs more, or the second one evaluates in slot -1.
SLOTS = 64
FLAGS = ("-O2", "-fPIC", "-shared", f"-DCASADI_MAX_NUM_THREADS={SLOTS}")
POLICY_ENV = "SPHERE_TRACK_COMPILE"
POLICIES = ("background", "wait", "off")
STALE_BUILD_S = 600.0  # a background build marker older than this is a compiler that died
_warned: set[str] = set()
_live: dict[str, int] = {}  # library path -> Functions handed out and not yet collected (memory slots)
# name -> how often this process asked for a compiled function and got None (the interpreter ran
# it): a measurement (the bench) says which of its numbers are not the compiled path's
_fallbacks: dict[str, int] = {}


class CompileError(RuntimeError):
    """Generating, patching or compiling the C code failed (the message says which)."""


def compiler() -> str | None:
    """The C compiler to use: ``$CC``, else ``cc`` or ``gcc`` on PATH; None when there is none."""
    for name in (os.environ.get("CC"), "cc", "gcc"):
        if name:
            path = shutil.which(name)
            if path:
                return path
    return None


def machine() -> list[str]:
    """What a library's machine code is for: the OS and the processor type (a cluster's nodes
    may share one cache, ``$HOME/.cache``, across partitions of different processors)."""
    import platform
    import sys

    return [sys.platform, platform.machine()]


def source_hash(modules: Iterable[str]) -> str:
    """A hash of the source files of these modules (dotted names): a change to the code that
    builds a function changes its key, so a stale library is never loaded."""
    import importlib.util

    h = hashlib.sha256()
    for mod in sorted(set(modules)):
        spec = importlib.util.find_spec(mod)
        origin = spec.origin if spec is not None else None
        h.update(mod.encode())
        if origin and os.path.isfile(origin):
            h.update(Path(origin).read_bytes())
    return h.hexdigest()[:16]


def library_path(name: str, key: str) -> Path:
    return cache_dir() / "compiled" / f"{name}-{key}.so"


def fallbacks() -> dict[str, int]:
    """How often each function asked for compiled in this process was evaluated through the
    interpreter instead (a copy: compare two to see what one measurement fell back on)."""
    return dict(_fallbacks)


def _fell_back(name: str) -> None:
    _fallbacks[name] = _fallbacks.get(name, 0) + 1


def _release(path: str) -> None:
    _live[path] = max(_live.get(path, 1) - 1, 0)


def _warn_once(reason: str, what: str,
               instead: str = "evaluating it through CasADi instead (slower, same numbers)") -> None:
    if reason not in _warned:
        _warned.add(reason)
        warnings.warn(f"{what}: {reason}; {instead}", RuntimeWarning, stacklevel=3)


def _require_compiler(cc: str | None) -> str:
    cc = cc or compiler()
    if cc is None:
        raise CompileError("no C compiler found (set $CC, or install gcc)")
    return cc


def _compile_argv(cc: str, src: Path, out: Path, flags: tuple[str, ...] = ()) -> list[str]:
    """The one compiler command line, for the foreground and the background build alike
    (``flags``: a Python extension's include dir)."""
    return [cc, *FLAGS, *flags, str(src), "-o", str(out), "-lm"]


@contextlib.contextmanager
def waiting() -> Iterator[None]:
    """For the block, the default ``background`` policy is ``wait``: a missing library is compiled
    before its first use (a measurement, a warm-up), not in the background while the block runs
    interpreted. ``off``, or a value ``policy`` refuses, is left as it is. The caller's setting comes back."""
    saved = os.environ.get(POLICY_ENV)
    try:
        if policy() == "background":
            os.environ[POLICY_ENV] = "wait"
    except CompileError:
        pass  # each load warns about the bad value and interprets
    try:
        yield
    finally:
        if saved is None:
            os.environ.pop(POLICY_ENV, None)
        else:
            os.environ[POLICY_ENV] = saved


def policy() -> str:
    value = os.environ.get(POLICY_ENV, "background").strip().lower() or "background"
    if value not in POLICIES:
        raise CompileError(f"${POLICY_ENV} must be one of {', '.join(POLICIES)} (got {value!r})")
    return value


def _write_source(path: Path, generate: Callable[[], "ca.Function"], patch: Callable[[str], str] | None) -> None:
    import casadi as ca

    made = generate()
    if isinstance(made, str):  # C source as it is (a Python extension: plant/rhs_shim.py)
        path.write_text(made)
        return
    gen = ca.CodeGenerator(path.name, {"with_header": False})
    for fn in made if isinstance(made, (list, tuple)) else [made]:  # several: one library, shared code once
        gen.add(fn)
    gen.generate(str(path.parent) + os.sep)
    if patch is not None:
        path.write_text(patch(path.read_text()))


def _daily_prune() -> None:
    """A new key is about to be compiled: old keys' libraries pile up unless something prunes
    them, so the cache's default prune runs here, at most once a day (cache_prune.daily). It never
    fails the compile."""
    from sphere_track import cache_prune

    try:
        done = cache_prune.daily()
    except Exception as exc:  # noqa: BLE001 - a prune that fails leaves the cache as it was
        log.debug("daily cache prune failed: %s", exc)
        return
    gone = done.total(done.removed) if done is not None else None
    if gone is not None and gone.files:
        log.info("cache: removed %d files (%.1f MB) not used in %g days (`sphere-track cache --prune`)",
                 gone.files, gone.bytes / 1e6, cache_prune.DEFAULT_DAYS)


def build_under_way(marker_mtime: float, now: float) -> bool:
    """Whether a background build's ``.building`` marker, written at ``marker_mtime``, is a
    compiler at work: written within STALE_BUILD_S of ``now``, either side (one far in the future,
    a clock that was ahead, is not "just now" for as long). Its write time only: reading the marker
    is no build. The one rule for this module and ``cache --prune`` (sphere_track.cache_prune)."""
    return abs(now - marker_mtime) < STALE_BUILD_S


def compile_in_background(
    name: str,
    key: str,
    generate: Callable[[], "ca.Function"],
    patch: Callable[[str], str] | None = None,
    cc: str | None = None,
    flags: tuple[str, ...] = (),
) -> bool:
    """Generate the C code now and hand it to a detached compiler process that installs the
    library when done. False when nothing was started: another process is building this key, or
    an earlier build of it failed. Raises CompileError (no compiler, a patch that does not fit)."""
    import shlex

    so = library_path(name, key)
    cc = _require_compiler(cc)
    _daily_prune()
    failed = so.with_suffix(".failed")
    if failed.is_file():
        first = (failed.read_text(errors="replace").strip().splitlines() or ["(no output)"])[0]
        raise CompileError(f"an earlier compile of {name} failed ({failed}): {first}")
    so.parent.mkdir(parents=True, exist_ok=True)
    marker = so.with_suffix(".building")
    try:
        fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        try:
            if build_under_way(marker.stat().st_mtime, time.time()):  # someone is on it
                return False
            marker.unlink()
            fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except OSError:
            return False
    os.close(fd)
    work = Path(tempfile.mkdtemp(prefix=f".{so.stem}-", dir=so.parent))
    try:
        src = work / f"{name}.c"  # CodeGenerator wants an identifier for a file name
        _write_source(src, generate, patch)
    except BaseException:
        marker.unlink(missing_ok=True)
        shutil.rmtree(work, ignore_errors=True)
        raise
    tmp = work / so.name
    q = shlex.quote
    # A compiler killed by a signal (the OOM killer, the machine going down) says nothing about the
    # code: no .failed then, and a later run tries again (it was recorded "Killed", never retried).
    # Nor does a full disk (the compiler exits 1 saying so): tried again once there is room.
    script = (f"{shlex.join(_compile_argv(cc, src, tmp, flags))} 2> {q(str(failed) + '.tmp')}; rc=$?; "
              f"if [ $rc -eq 0 ]; then mv -f {q(str(tmp))} {q(str(so))}; rm -f {q(str(failed) + '.tmp')}; "
              f"elif [ $rc -gt 128 ] || grep -q 'No space left on device' {q(str(failed) + '.tmp')}; "
              f"then rm -f {q(str(failed) + '.tmp')} {q(str(tmp))}; "
              f"else mv -f {q(str(failed) + '.tmp')} {q(str(failed))}; rm -f {q(str(tmp))}; fi; "
              f"rm -rf {q(str(work))}; rm -f {q(str(marker))}")
    # At a lower priority: the run that started it (interpreted meanwhile) keeps its core, and the
    # build takes what is left (a cold first run was slowed by its own compilers).
    nice = ["nice", "-n", "10"] if shutil.which("nice") else []
    subprocess.Popen([*nice, "/bin/sh", "-c", script], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                     stderr=subprocess.DEVNULL, start_new_session=True)
    log.info("compiling %s in the background (cached in %s); this run uses CasADi's interpreter", name, so.parent)
    return True


def build_library(
    name: str,
    key: str,
    generate: Callable[[], "ca.Function"],
    patch: Callable[[str], str] | None = None,
    cc: str | None = None,
    flags: tuple[str, ...] = (),
) -> Path:
    """The compiled library of ``generate()`` for this key: from the cache, or generated, patched
    (``patch(source) -> source``), compiled and cached now. Raises CompileError."""
    so = library_path(name, key)
    if so.is_file():
        return so
    cc = _require_compiler(cc)
    _daily_prune()
    with file_lock(so.with_suffix(".lock")):
        if so.is_file():  # another process compiled it while this one waited
            return so
        t0 = time.perf_counter()
        log.info("compiling %s to C once (cached in %s)", name, so.parent)
        # named after the key, like a background build's: a prune keeps it while the lock is held
        with tempfile.TemporaryDirectory(prefix=f".{so.stem}-", dir=so.parent) as tmp:
            c_file = Path(tmp) / f"{name}.c"
            _write_source(c_file, generate, patch)
            out = Path(tmp) / so.name
            proc = subprocess.run(_compile_argv(cc, c_file, out, flags), capture_output=True, text=True)
            if proc.returncode != 0:
                first = (proc.stderr.strip().splitlines() or ["(no output)"])[0]
                raise CompileError(f"{Path(cc).name} failed on {name}: {first}")
            os.replace(out, so)  # atomic: a reader sees no library or a whole one
        log.info("compiled %s in %.1f s", name, time.perf_counter() - t0)
    return so


def _library_by_policy(name: str, key: str, generate, patch, cc: str | None, flags: tuple[str, ...] = ()) -> Path | None:
    """The library of this key: cached, or built now (``wait``); None when it is being built in
    the background or compiling is off (``$SPHERE_TRACK_COMPILE``). Raises CompileError."""
    so = library_path(name, key)
    if so.is_file():
        return so
    how = policy()
    if how == "off":
        return None
    if how == "background":
        compile_in_background(name, key, generate, patch, cc, flags)
        return None
    return build_library(name, key, generate, patch, cc, flags)


def _held_library(name: str, key: str, generate, patch, cc: str | None, flags: tuple[str, ...] = ()) -> Path | None:
    """``_library_by_policy``'s library, marked used and held by this process for its lifetime
    (``cache.hold``: what ``sphere-track cache --prune`` keeps). Looked up once more when a prune
    removed it in the moment between finding it and holding it."""
    for _ in range(2):
        so = _library_by_policy(name, key, generate, patch, cc, flags)
        if so is None or hold(so):
            return so
    return None


def sibling(name: str, library: Path) -> "ca.Function | None":
    """Another function of a library that :func:`load` returned (one whose ``generate`` made
    several), or None (one warning) when it cannot be had: this process holds ``SLOTS`` of
    the library's functions already, or CasADi cannot load it."""
    import casadi as ca

    if _live.get(str(library), 0) >= SLOTS:
        _warn_once(f"{SLOTS} holders of {library.name} are alive in this process", f"loading {name}")
        _fell_back(name)
        return None
    try:
        fn = ca.external(name, str(library))
    except RuntimeError as exc:
        _warn_once(f"{library.name} has no function {name} ({str(exc).splitlines()[0] if str(exc) else ''})",
                   f"loading {name}")
        _fell_back(name)
        return None
    _live[str(library)] = _live.get(str(library), 0) + 1
    weakref.finalize(fn, _release, str(library))
    return fn


def load(
    name: str,
    key_parts: object,
    sources: Iterable[str],
    generate: Callable[[], "ca.Function"],
    patch: Callable[[str], str] | None = None,
) -> tuple["ca.Function", Path] | None:
    """``generate()`` compiled (from the cache when it is there): the external Function and its
    library's path, or None when it is not available to this run: being compiled in the
    background (the default policy, module docstring), switched off, or impossible here (one
    warning naming why). ``name`` is the Function's name; ``key_parts`` describes everything its
    expressions depend on besides the ``sources`` modules. ``generate`` may return several
    Functions, ``name``'s first: they share one library (and the code they share is generated
    once); :func:`sibling` loads the others."""
    import casadi as ca

    cc = compiler()
    # not the compiler's name: a node without one still loads what another compiled into a shared cache;
    # but the machine's type: an aarch64 node's library of the same key is one this x86_64 node cannot
    # load, and removed it (below), and the other node this one's, every run interpreted on both
    key = key_of(name, key_parts, source_hash([*sources, __name__]), ca.__version__, FLAGS, machine())
    so = library_path(name, key)
    if _live.get(str(so), 0) >= SLOTS:
        # each evaluation buffer holds one of the library's SLOTS memory slots; one more would
        # evaluate out of bounds, so this holder gets the interpreter instead
        _warn_once(f"{SLOTS} holders of {so.name} are alive in this process", f"compiling {name}")
        _fell_back(name)
        return None
    try:
        so = _held_library(name, key, generate, patch, cc)
        if so is None:
            _fell_back(name)
            return None
        try:
            fn = ca.external(name, str(so))
        except RuntimeError as exc:
            release(so)
            if "Too many open files" in str(exc):  # this process's limit (ulimit -n), not the library's fault
                raise OSError(errno.EMFILE, f"too many open files to load {so.name} (ulimit -n)") from None
            # a library CasADi cannot load (truncated by a full disk, another CasADi build):
            # drop it, so that the next run builds it again, and use the interpreter now
            so.unlink(missing_ok=True)
            raise CompileError(f"{so} could not be loaded and was removed; the next run rebuilds it") from None
        _live[str(so)] = _live.get(str(so), 0) + 1
        weakref.finalize(fn, _release, str(so))
        return fn, so
    except CompileError as exc:
        _warn_once(str(exc), f"compiling {name}")
    except (OSError, RuntimeError) as exc:  # unwritable cache, a library CasADi cannot load
        _warn_once(f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}", f"compiling {name}")
    _fell_back(name)
    return None


def one_type_module(module: str, type_name: str, doc: str, methods: bool = False) -> str:
    """The C that ends a Python extension ``module`` holding one type ``type_name``: its type object
    and the module's init. The source before it defines the struct ``type_name`` and its
    ``<type_name>_init``, ``_dealloc`` and ``_call`` (and ``<type_name>_methods`` with ``methods``)."""
    t = type_name
    return f"""
static PyTypeObject {t}Type = {{
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "{module}.{t}",
    .tp_basicsize = sizeof({t}),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "{doc}",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc){t}_init,
    .tp_dealloc = (destructor){t}_dealloc,
    .tp_call = (ternaryfunc){t}_call,{f"{chr(10)}    .tp_methods = {t}_methods," if methods else ""}
}};

static struct PyModuleDef module = {{PyModuleDef_HEAD_INIT, "{module}", NULL, -1, NULL}};

PyMODINIT_FUNC PyInit_{module}(void) {{
    if (PyType_Ready(&{t}Type) < 0) return NULL;
    PyObject* m = PyModule_Create(&module);
    if (m == NULL) return NULL;
    Py_INCREF(&{t}Type);
    if (PyModule_AddObject(m, "{t}", (PyObject*)&{t}Type) < 0) {{ Py_DECREF(&{t}Type); Py_DECREF(m); return NULL; }}
    return m;
}}
"""


class Entry(NamedTuple):
    """A compiled CasADi function called by its address from our own C (``entry``): the address,
    its argument and result slot counts, its work arrays and its memory slot."""

    address: int
    sz_arg: int
    sz_res: int
    iw: np.ndarray
    w: np.ndarray
    mem: int


def entry(library: Path, name: str, owner: object) -> Entry | None:
    """The function ``name`` of the compiled ``library``, to be called by its address, or None
    when its work sizes cannot be read or no memory slot is free. The library stays loaded and the
    work arrays alive as long as ``owner`` (the Python object holding the C caller), and the slot
    goes back to the library then."""
    import ctypes

    import numpy as np

    lib = ctypes.CDLL(str(library))
    work = getattr(lib, f"{name}_work")
    work.restype = ctypes.c_int
    sizes = [ctypes.c_longlong(0) for _ in range(4)]
    if work(*(ctypes.byref(s) for s in sizes)):
        return None
    sz_arg, sz_res, sz_iw, sz_w = (max(int(s.value), 1) for s in sizes)
    checkout, release = getattr(lib, f"{name}_checkout", None), getattr(lib, f"{name}_release", None)
    if checkout is not None:
        checkout.restype = ctypes.c_int
    mem = int(checkout()) if checkout is not None else 0
    if mem < 0:  # every slot of this library is held in this process
        return None
    e = Entry(ctypes.cast(getattr(lib, name), ctypes.c_void_p).value, sz_arg, sz_res,
              np.zeros(sz_iw, dtype=np.int64), np.zeros(sz_w), mem)
    weakref.finalize(owner, _give_back, release, mem, (lib, e))
    return e


def extension_entry(module, library: Path, name: str, owner: object) -> tuple[object, Entry] | None:
    """(``module``, ``entry(library, name, owner)``): what one of our extensions needs to call the
    compiled function ``name`` from C; None when the extension (``module``, an ``Extension``'s
    module or None) or the entry is not to be had, and the caller stays in Python."""
    if module is None:
        return None
    e = entry(library, name, owner)
    return None if e is None else (module, e)


def _give_back(release, mem: int, _keep: tuple) -> None:
    if release is not None:
        release(mem)


class Extension:
    """One Python extension of our own C (``load_extension``), asked for per process: ``module()``
    gives it, or None. A miss is asked again by the next caller (a pool worker or a long process
    picks the module up once its background build has landed: the ask is a key hash and a file
    test, and a build in progress or one that failed is not started again); only a loaded module,
    or a Python without its headers (nothing the user must fix: the caller stays in Python,
    quietly), is final. Keyed by the Python ABI and the headers' path."""

    def __init__(self, name: str, sources: Iterable[str], generate: Callable[[], str], instead: str) -> None:
        self.name, self.sources, self.generate, self.instead = name, list(sources), generate, instead
        self._module = None
        self._final = False

    def module(self):
        if self._final:
            if self._module is None:
                _fell_back(self.name)
            return self._module
        import sysconfig

        include = sysconfig.get_paths().get("include")
        if not include or not (Path(include) / "Python.h").is_file():
            self._final = True
            _fell_back(self.name)
            return None
        key = {"python": sysconfig.get_python_version(), "soabi": sysconfig.get_config_var("SOABI"), "include": include}
        self._module = load_extension(self.name, key, self.sources, self.generate, flags=(f"-I{include}",),
                                      instead=self.instead)
        self._final = self._module is not None
        return self._module


def load_extension(
    name: str,
    key_parts: object,
    sources: Iterable[str],
    generate: Callable[[], str],
    flags: tuple[str, ...] = (),
    instead: str = "using the Python code instead (slower, same numbers)",
):
    """A Python extension module of our own C (``generate()`` returns its source, whose init
    function is ``PyInit_<name>``), compiled once and cached like the CasADi libraries, under the
    same policy (``$SPHERE_TRACK_COMPILE``: built in the background on a miss, waited for, or
    off). The module, or None when it is not available to this run (one warning naming why when
    it cannot be had: no compiler, no Python headers, a failed compile)."""
    import importlib.machinery
    import importlib.util

    key = key_of(name, key_parts, source_hash([*sources, __name__]), FLAGS, flags)
    try:
        so = _held_library(name, key, generate, None, None, flags)
        if so is None:
            _fell_back(name)
            return None
        loader = importlib.machinery.ExtensionFileLoader(name, str(so))
        spec = importlib.util.spec_from_file_location(name, str(so), loader=loader)
        module = importlib.util.module_from_spec(spec)
        loader.exec_module(module)
        return module
    except CompileError as exc:
        _warn_once(str(exc), f"compiling {name}", instead)
    except (OSError, ImportError) as exc:  # unwritable cache, a library Python cannot load
        _warn_once(f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}", f"compiling {name}",
                   instead)
    _fell_back(name)
    return None
