"""Compiled kernels that cannot run stale code: numba's disk cache keyed on the sources' hash.

Every numba kernel of the workspace is decorated with :func:`njit` from here (same options as
``numba.njit``; the cache is always on)::

    from pmsm_common.jit import njit

    @njit(error_model='numpy', inline='always')
    def law_core(...): ...

Why not ``numba.njit(cache=True)``: numba stamps a cached kernel with the content of the one
file that defines it. A kernel that inlines or calls a kernel of another module (the tuner's
loop in ``pmsm_acs_tuner.closed_loop`` inlines ``law_core`` of ``pmsm_controller.law``, which
calls ``pmsm_controller.fuzzy``) is compiled together with that code, so after the other module
changes numba hands back the old machine code: the tuner would tune a law that is not the one
the node runs.

Here a kernel's cache is keyed on :func:`source_hash` of its module: the SHA-256 of that
module's source and of every workspace module (top-level name ``pmsm_*``) it imports,
transitively, read statically from the ``import`` statements (parent packages'
``__init__.py`` included), together with the Python, numba and numpy versions. That covers
every function a kernel can inline or call and every module constant it can freeze in. The
hash names the cache folder and is the index's source stamp (see numba's
``numba/core/caching.py``: ``IndexDataCacheFile`` drops an index whose stamp differs), so:

* any edit of a kernel module or of code it imports recompiles it, and a revert finds the
  earlier compilation again (one folder per source version);
* two trees with the same sources (the editable checkout and colcon's ``install/``) share one
  compiled cache: the first call from an install tree loads instead of compiling.

A kernel must take data read from files (drive profile, rule tables) as arguments, never as
module globals computed at import: numba freezes globals into the machine code, and a file's
content is not part of the hash.

Where the cache lives (:func:`cache_root`): ``$PMSM_NUMBA_CACHE_DIR`` if set, else
``${XDG_CACHE_HOME:-~/.cache}/pmsm/numba``: outside any checkout or virtual environment, so a
fresh clone, a new venv and colcon's ``install/`` tree of the same sources load what any of
them compiled (the hash holds the Python, numba and numpy versions, numba's index the CPU).
Under it, one folder ``<module>-<hash16>`` per kernel module and source version; a new folder
prunes its module's folders to the :data:`KEEP` most recently used (:func:`prune`). If the
root cannot be written the kernels still run, compiled in each process, with one warning.

Compiled on first use, loaded lazily
------------------------------------
Nothing is compiled ahead: a kernel is loaded from the cache, or compiled and saved, at its
first call with a new signature, so a command pays only for the kernels it runs. numba itself
is imported only then: :func:`njit` returns a :class:`Kernel` that makes its numba dispatcher
at the first call (or attribute access) of any kernel, and at that moment every kernel of the
process gets its dispatcher and every module global that names a :class:`Kernel` (or
:data:`prange`) is replaced by the dispatcher (or ``numba.prange``), so compiled callers see
numba's own objects. A process that imports kernel modules without running a kernel (a node
that only declares its parameters, the simulated LTI plant) never imports numba.

Processes that need the same kernel at the same time compile it once: a cache miss takes an
exclusive lock (``fcntl.flock``) on the kernel's lock file in its cache folder, looks again,
and compiles only when no other process saved it meanwhile; the others wait and load it. So
independent processes (a tuner and a controller starting together, a warm-up helper beside
the command it speeds up) compile different kernels in parallel and never the same one twice.
"""

from __future__ import annotations

import ast
import errno
import functools
import hashlib
import importlib.util
import os
import shutil
import sys
import tempfile
import threading
import time
import warnings
from pathlib import Path

__all__ = ['ENV_CACHE_DIR', 'WORKSPACE_PREFIX', 'KEEP', 'Kernel', 'njit', 'prange',
           'cache_root', 'module_sources', 'source_hash', 'cache_dir', 'kernels', 'loaded',
           'prune']

ENV_CACHE_DIR = 'PMSM_NUMBA_CACHE_DIR'
"""Environment variable that overrides the cache root."""
WORKSPACE_PREFIX = 'pmsm_'
"""Top-level packages whose sources key the cache (the workspace's packages)."""
KEEP = 8
"""Source versions kept per kernel module (the most recently used ones)."""
LOCK_TIMEOUT = 900.0
"""Longest wait [s] for another process's compilation of a kernel; then compile anyway."""
_FORMAT = 1  # bump to invalidate every cache written by an earlier layout of this module
_KERNELS: list[Kernel] = []
_LOAD_LOCK = threading.RLock()
_loaded = False


def cache_root() -> Path:
    """The folder that holds every kernel module's cache (see the module docstring)."""
    env = os.environ.get(ENV_CACHE_DIR)
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get('XDG_CACHE_HOME') or str(Path.home() / '.cache')
    return Path(xdg) / 'pmsm' / 'numba'


def _module_file(name: str) -> Path | None:
    """The source file of workspace module ``name`` (without importing it), or None."""
    mod = sys.modules.get(name)
    origin = getattr(getattr(mod, '__spec__', None), 'origin', None)
    if origin is None:
        parts = name.split('.')
        try:
            top = importlib.util.find_spec(parts[0])
        except (ImportError, ValueError):
            return None
        if top is None:
            return None
        if len(parts) == 1:
            origin = top.origin
        else:
            for base in top.submodule_search_locations or ():
                d = Path(base).joinpath(*parts[1:-1])
                for cand in (d / f'{parts[-1]}.py', d / parts[-1] / '__init__.py'):
                    if cand.is_file():
                        return cand.resolve()
            return None
    if origin is None or not origin.endswith('.py') or not os.path.isfile(origin):
        return None
    return Path(origin).resolve()


def _imported_names(path: Path, module: str) -> set[str]:
    """Absolute names of every module ``path`` (module ``module``) may import from."""
    tree = ast.parse(path.read_bytes(), filename=str(path))
    package = module if path.name == '__init__.py' else module.rpartition('.')[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split('.') if package else []
                base = base[:len(base) - (node.level - 1)]
                pkg = '.'.join(base + ([node.module] if node.module else []))
            else:
                pkg = node.module or ''
            if pkg:
                out.add(pkg)
                # ``from pkg import name``: name may be a submodule
                out.update(f'{pkg}.{a.name}' for a in node.names if a.name != '*')
    return out


def _with_parents(name: str) -> list[str]:
    parts = name.split('.')
    return ['.'.join(parts[:i]) for i in range(1, len(parts) + 1)]


@functools.cache
def module_sources(path: str | Path, module: str) -> tuple[tuple[str, Path], ...]:
    """``(module name, file)`` of module ``module`` (source ``path``) and of every workspace
    module it imports, transitively, with their parent packages; sorted by name."""
    found: dict[str, Path] = {}
    todo: list[tuple[str, Path]] = [(module, Path(path).resolve())]
    for parent in _with_parents(module)[:-1]:
        f = _module_file(parent) if parent.startswith(WORKSPACE_PREFIX) else None
        if f is not None:
            todo.append((parent, f))
    while todo:
        name, f = todo.pop()
        if name in found:
            continue
        found[name] = f
        for imp in _imported_names(f, name):
            for cand in _with_parents(imp):
                if cand in found or not cand.split('.')[0].startswith(WORKSPACE_PREFIX):
                    continue
                cf = _module_file(cand)
                if cf is not None:
                    todo.append((cand, cf))
    return tuple(sorted(found.items()))


@functools.cache
def source_hash(path: str | Path, module: str) -> str:
    """SHA-256 (hex) of :func:`module_sources` (names and contents) and of the Python, numba
    and numpy versions: the key of module ``module``'s compiled kernels."""
    import numba
    import numpy as np

    h = hashlib.sha256()
    h.update(f'pmsm-jit {_FORMAT} py{sys.version_info[:3]} numba {numba.__version__} '
             f'numpy {np.__version__}\n'.encode())
    for name, f in module_sources(path, module):
        h.update(name.encode() + b'\0' + hashlib.sha256(f.read_bytes()).digest())
    return h.hexdigest()


def _module_name(py_func) -> str:
    name = py_func.__module__
    if not name or name == '__main__':
        name = Path(py_func.__code__.co_filename).stem
    return name


def cache_dir(py_func) -> Path:
    """The cache folder of the kernel whose Python function is ``py_func``."""
    module = _module_name(py_func)
    digest = source_hash(py_func.__code__.co_filename, module)
    return cache_root() / f'{module}-{digest[:16]}'


def _split(d: Path) -> tuple[str, str] | None:
    name, sep, digest = d.name.rpartition('-')
    if sep and len(digest) == 16 and d.is_dir():
        return name, digest
    return None


def prune(modules=None, keep: int = KEEP) -> list[Path]:
    """Remove cache folders beyond the ``keep`` most recently used source versions of each
    kernel module in ``modules`` (default: every module with a folder); returns the folders
    removed. A folder's time of use is its modification time (set whenever a process attaches
    a kernel to it)."""
    root = cache_root()
    removed: list[Path] = []
    if not root.is_dir():
        return removed
    by_module: dict[str, list[tuple[float, Path]]] = {}
    for d in root.iterdir():
        nd = _split(d)
        if nd is None or (modules is not None and nd[0] not in modules):
            continue
        try:
            by_module.setdefault(nd[0], []).append((d.stat().st_mtime, d))
        except OSError:
            continue
    for folders in by_module.values():
        for _, d in sorted(folders, reverse=True)[keep:]:
            shutil.rmtree(d, ignore_errors=True)
            removed.append(d)
    return removed


def _lock(path: str) -> int | None:
    """An exclusive ``flock`` on ``path`` (created if missing); the file descriptor, or None
    when it cannot be taken (no fcntl, an unwritable folder, :data:`LOCK_TIMEOUT` passed)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        return None
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:
        return None
    deadline = time.monotonic() + LOCK_TIMEOUT
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return fd
        except OSError as exc:
            if exc.errno not in (errno.EAGAIN, errno.EACCES) or time.monotonic() > deadline:
                os.close(fd)
                return None
        # another process compiles this kernel: poll its lock (flock has no timeout)
        time.sleep(0.05)


def _unlock(fd: int | None) -> None:
    if fd is not None:
        os.close(fd)   # closing the descriptor releases the flock


@functools.cache
def _numba_classes():
    """numba's cache classes with the source-hash locator and the compile lock (made once
    numba is imported)."""
    from numba.core import caching

    class SourceHashLocator(caching._CacheLocator):
        """numba cache locator: folder and source stamp from :func:`source_hash` (the
        kernel's module and everything it imports from the workspace), not from one file."""

        def __init__(self, py_func, py_file):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            self._stamp = source_hash(py_file, _module_name(py_func))
            self._cache_path = str(cache_dir(py_func))

        def get_cache_path(self):
            return self._cache_path

        def get_source_stamp(self):
            return self._stamp

        def get_disambiguator(self):
            return str(self._lineno)

        def ensure_cache_path(self):
            new = not os.path.isdir(self._cache_path)
            super().ensure_cache_path()
            _mark_used(self._cache_path)
            if new:
                prune([Path(self._cache_path).name.rpartition('-')[0]])

        @classmethod
        def from_function(cls, py_func, py_file):
            if not os.path.isfile(py_file):
                return None
            self = cls(py_func, py_file)
            try:
                self.ensure_cache_path()
            except OSError:
                return None
            return self

    class _SourceHashImpl(caching.CompileResultCacheImpl):
        _locator_classes = [SourceHashLocator]

    class SourceHashCache(caching.FunctionCache):
        """numba's per-function cache with :class:`SourceHashLocator` as its only locator
        (no fall-back to the per-file stamp of numba's own locators); a miss takes the
        kernel's compile lock and looks again, so concurrent processes compile it once."""

        _impl_class = _SourceHashImpl

        def __init__(self, py_func):
            super().__init__(py_func)
            self._lock_path = os.path.join(self._cache_path,
                                           f'{self._impl.filename_base}.lock')
            self._held: int | None = None

        def load_overload(self, sig, target_context):
            data = super().load_overload(sig, target_context)
            if data is None and self._enabled and self._held is None:
                self._held = _lock(self._lock_path)
                data = super().load_overload(sig, target_context)   # saved meanwhile?
                if data is not None:
                    self.release()
            return data

        def save_overload(self, sig, data):
            try:
                super().save_overload(sig, data)
            finally:
                self.release()

        def release(self) -> None:
            """Release the compile lock (after the save, or when the compilation failed)."""
            fd, self._held = self._held, None
            _unlock(fd)

    return SourceHashLocator, SourceHashCache


@functools.cache
def _mark_used(path: str) -> None:
    try:
        os.utime(path)
    except OSError:
        pass


def __getattr__(name: str):
    # numba's cache classes exist once numba is imported (tests and docs name them here)
    if name in ('SourceHashLocator', 'SourceHashCache'):
        locator, cache = _numba_classes()
        return locator if name == 'SourceHashLocator' else cache
    raise AttributeError(f'module {__name__!r} has no attribute {name!r}')


@functools.cache
def _unusable(root: Path) -> str | None:
    try:
        root.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=root).close()
    except OSError as exc:
        return f'{exc.strerror or exc}'
    return None


@functools.cache
def _warn_once(text: str) -> None:
    warnings.warn(text, RuntimeWarning, stacklevel=3)


def _attach_cache(disp) -> None:
    root = cache_root()
    why = _unusable(root)
    if why is None:
        try:
            disp._cache = _numba_classes()[1](disp.py_func)
        except (RuntimeError, OSError) as exc:
            why = str(exc)
        else:
            compile_ = disp.compile

            def compile(sig, _compile=compile_, _cache=disp._cache):
                try:
                    return _compile(sig)
                finally:
                    _cache.release()   # a failed compilation leaves no lock behind

            disp.compile = compile
            return
    _warn_once(f'pmsm numba cache {root} not usable ({why}): kernels compile in every '
               f'process (set {ENV_CACHE_DIR} to a writable folder)')


def _make(fn, options: dict):
    import numba
    from numba.core.dispatcher import Dispatcher

    disp = numba.njit(**options)(fn)
    if isinstance(disp, Dispatcher):  # not under NUMBA_DISABLE_JIT
        _attach_cache(disp)
    return disp


class _Prange:
    """Stands for ``numba.prange`` in a kernel module until numba is loaded (then every module
    global bound to it is ``numba.prange``); called from Python it is ``range``."""

    def __call__(self, *args):
        return range(*args)

    def __repr__(self) -> str:
        return 'pmsm_common.jit.prange'


_PRANGE = _Prange()
prange = _PRANGE
"""``numba.prange`` for kernels: ``from pmsm_common.jit import prange`` (see the module
docstring: numba is imported at the first kernel call, not with the kernel's module)."""


class Kernel:
    """A kernel decorated by :func:`njit`: its numba dispatcher (:attr:`dispatcher`) is made at
    the first call or attribute access of any kernel of the process (numba imported then);
    calls and attributes (``stats``, ``signatures``, ...) go to the dispatcher."""

    def __init__(self, fn, options: dict) -> None:
        functools.update_wrapper(self, fn)
        self.py_func = fn
        self._options = options
        self._dispatcher = None

    @property
    def dispatcher(self):
        """numba's dispatcher of this kernel (the plain function under NUMBA_DISABLE_JIT)."""
        if self._dispatcher is None:
            _load()
        return self._dispatcher

    def __call__(self, *args, **kwargs):
        return self.dispatcher(*args, **kwargs)

    def __getattr__(self, name: str):
        if name.startswith('__'):
            raise AttributeError(name)
        return getattr(self.dispatcher, name)

    def __repr__(self) -> str:
        return f'<pmsm_common.jit.Kernel {self.__module__}.{self.__qualname__}>'


def _load() -> None:
    """Import numba, make every pending kernel's dispatcher, and rebind module globals that
    name a :class:`Kernel` or :data:`prange` to numba's objects (see the module docstring)."""
    global _loaded
    with _LOAD_LOCK:
        if _loaded:
            return
        import numba
        from numba.core.typing.typeof import typeof_impl

        for k in _KERNELS:
            if k._dispatcher is None:
                k._dispatcher = _make(k.py_func, k._options)

        @typeof_impl.register(Kernel)
        def _typeof_kernel(val, c):
            # a Kernel left in a closure or a container: typed as its dispatcher
            return typeof_impl(val.dispatcher, c)

        _loaded = True
        stand_in = _PRANGE
        for mod in list(sys.modules.values()):
            try:
                # not getattr: a lazily loaded module of another library would load itself
                d = object.__getattribute__(mod, '__dict__')
            except AttributeError:
                continue
            if not isinstance(d, dict):
                continue
            for name, v in list(d.items()):
                if type(v) is Kernel:
                    d[name] = v._dispatcher
                elif v is stand_in and name != '_PRANGE':
                    d[name] = numba.prange   # this module's own ``prange`` included


def loaded() -> bool:
    """True once numba is imported and the kernels have their dispatchers."""
    return _loaded


def njit(func=None, **options):
    """``numba.njit`` with the source-hash cache (``SourceHashCache``) always on, made lazily.

    Takes numba's options except ``cache``; use it bare (``@njit``) or with options
    (``@njit(error_model='numpy', inline='always')``). Returns a :class:`Kernel` while numba
    is not loaded yet, numba's dispatcher afterwards."""
    if 'cache' in options:
        raise TypeError('pmsm_common.jit.njit: no cache option (the source-hash cache is '
                        'always on)')

    def wrap(fn):
        k = Kernel(fn, options)
        with _LOAD_LOCK:
            _KERNELS.append(k)
            if not _loaded:
                return k
        k._dispatcher = _make(fn, options)
        return k._dispatcher

    return wrap if func is None else wrap(func)


def kernels() -> list:
    """The dispatchers of every kernel decorated by :func:`njit` in this process so far (numba
    is loaded if it was not)."""
    _load()
    return [k.dispatcher for k in _KERNELS]
