"""The kernels' numba cache is keyed on the hash of their sources (pmsm_common.jit).

A probe package in a temporary folder has a kernel in ``a.py`` that inlines a function of
``b.py``; editing only ``b.py`` must change the kernel's result in the next process, and the
revert must find the first compilation again. numba's own ``cache=True`` on the same two files
is the control: it hands back the stale machine code.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pmsm_common import jit

A = '''
{imp}
from {pkg}.b import scale

@{deco}
def kernel(x):
    return scale(x) + 1.0
'''
B = '''
{imp}

K = {k}

@{deco_inline}
def scale(x):
    return K * x
'''
DRIVER = '''
import sys
import {pkg}.a as a
print(a.kernel(2.0), sum(a.kernel.stats.cache_misses.values()),
      sum(a.kernel.stats.cache_hits.values()), a.kernel.stats.cache_path)
'''
STYLES = {
    'pmsm_jitprobe': dict(imp='from pmsm_common.jit import njit', deco='njit',
                          deco_inline="njit(inline='always')"),
    'pmsm_jitprobe_plain': dict(imp='import numba', deco='numba.njit(cache=True)',
                                deco_inline="numba.njit(cache=True, inline='always')"),
}


def _write(root: Path, pkg: str, k: float) -> None:
    d = root / pkg
    d.mkdir(exist_ok=True)
    (d / '__init__.py').write_text('')
    (d / 'a.py').write_text(A.format(pkg=pkg, **STYLES[pkg]))
    (d / 'b.py').write_text(B.format(k=k, **STYLES[pkg]))


def _run(root: Path, pkg: str, cache: Path) -> tuple[float, int, int, str, str]:
    env = dict(os.environ, PMSM_NUMBA_CACHE_DIR=str(cache), PYTHONPATH=str(root))
    r = subprocess.run([sys.executable, '-c', DRIVER.format(pkg=pkg)], env=env, cwd=root,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    val, misses, hits, path = r.stdout.split()
    return float(val), int(misses), int(hits), path, r.stderr


def test_edit_of_an_inlined_module_recompiles_and_a_revert_loads(tmp_path):
    pkg = 'pmsm_jitprobe'
    cache = tmp_path / 'cache'
    _write(tmp_path, pkg, 1.0)
    v, misses, hits, path1, _ = _run(tmp_path, pkg, cache)
    assert (v, misses, hits) == (3.0, 1, 0)
    assert Path(path1).parent == cache and Path(path1).name.startswith(f'{pkg}.a-')
    assert _run(tmp_path, pkg, cache)[:3] == (3.0, 0, 1)  # loaded, not compiled
    _write(tmp_path, pkg, 5.0)  # only b.py changes
    v, misses, hits, path2, _ = _run(tmp_path, pkg, cache)
    assert (v, misses, hits) == (11.0, 1, 0) and path2 != path1
    _write(tmp_path, pkg, 1.0)  # revert
    assert _run(tmp_path, pkg, cache)[:4] == (3.0, 0, 1, path1)
    # nothing was written next to the sources
    assert not list((tmp_path / pkg).rglob('*.nb[ic]'))


def test_numbas_own_cache_runs_the_stale_code_the_control(tmp_path):
    pkg = 'pmsm_jitprobe_plain'
    _write(tmp_path, pkg, 1.0)
    assert _run(tmp_path, pkg, tmp_path / 'unused')[0] == 3.0
    _write(tmp_path, pkg, 5.0)
    v, misses, hits, _, _ = _run(tmp_path, pkg, tmp_path / 'unused')
    assert (v, misses, hits) == (3.0, 0, 1)  # stale: what pmsm_common.jit exists to prevent


def test_unwritable_cache_compiles_in_process_with_one_warning(tmp_path):
    pkg = 'pmsm_jitprobe'
    _write(tmp_path, pkg, 2.0)
    blocker = tmp_path / 'a_file'
    blocker.write_text('')
    v, misses, hits, _, err = _run(tmp_path, pkg, blocker / 'cache')
    assert (v, misses, hits) == (5.0, 1, 0)
    assert err.count('not usable') == 1 and 'PMSM_NUMBA_CACHE_DIR' in err


def test_sources_of_the_tuner_loop_cover_the_law_and_the_fuzzy_tuner():
    from pmsm_acs_tuner import closed_loop

    names = dict(jit.module_sources(closed_loop.__file__, 'pmsm_acs_tuner.closed_loop'))
    for m in ('pmsm_acs_tuner.closed_loop', 'pmsm_controller.law', 'pmsm_controller.fuzzy',
              'pmsm_common.jit', 'pmsm_controller', 'pmsm_acs_tuner'):
        assert m in names, m
    assert not any(n.split('.')[0] in ('numpy', 'numba', 'scipy') for n in names)
    d = jit.cache_dir(closed_loop.closed_loop_kernel.py_func)
    assert d.parent == jit.cache_root() and d.name.startswith('pmsm_acs_tuner.closed_loop-')
    assert isinstance(closed_loop.closed_loop_kernel._cache, jit.SourceHashCache)


def test_cache_root(monkeypatch, tmp_path):
    """Outside any checkout or venv: a fresh clone, a new venv and an install tree share it."""
    monkeypatch.setenv(jit.ENV_CACHE_DIR, str(tmp_path / 'c'))
    assert jit.cache_root() == tmp_path / 'c'
    monkeypatch.delenv(jit.ENV_CACHE_DIR)
    monkeypatch.setenv('XDG_CACHE_HOME', str(tmp_path / 'xdg'))
    assert jit.cache_root() == tmp_path / 'xdg' / 'pmsm' / 'numba'
    monkeypatch.delenv('XDG_CACHE_HOME')
    monkeypatch.setenv('HOME', str(tmp_path / 'home'))
    assert jit.cache_root() == tmp_path / 'home' / '.cache' / 'pmsm' / 'numba'


LAZY = """
import sys
import {pkg}.a as a
before = 'numba' in sys.modules
print(before, type(a.kernel).__name__, a.kernel(2.0), 'numba' in sys.modules,
      type(a.kernel).__name__, type(sys.modules['{pkg}.b'].scale).__name__)
"""


def test_numba_is_imported_at_the_first_kernel_call_not_with_the_module(tmp_path):
    """Importing a kernel module imports no numba; the first call does, and then the module
    globals (the kernel, and the inlined callee the caller compiles against) are numba's."""
    pkg = 'pmsm_jitprobe'
    _write(tmp_path, pkg, 3.0)
    env = dict(os.environ, PMSM_NUMBA_CACHE_DIR=str(tmp_path / 'cache'),
               PYTHONPATH=str(tmp_path))
    r = subprocess.run([sys.executable, '-c', LAZY.format(pkg=pkg)], env=env, cwd=tmp_path,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.split() == ['False', 'Kernel', '7.0', 'True', 'CPUDispatcher',
                                'CPUDispatcher']


def _holds_open(pid: int, path: Path) -> bool:
    fds = Path(f'/proc/{pid}/fd')
    try:
        return any(os.path.realpath(fd) == str(path) for fd in fds.iterdir())
    except OSError:
        return False


def test_a_process_waits_for_another_compiling_the_kernel_and_loads_it(tmp_path):
    """A cache miss takes the kernel's compile lock and looks again: a process that finds
    the lock taken waits, and loads what the holder saved instead of compiling it too."""
    import fcntl

    pkg = 'pmsm_jitprobe'
    _write(tmp_path, pkg, 1.0)
    shared, other = tmp_path / 'shared', tmp_path / 'other'
    # the folder and lock file the kernel will use (same sources: same folder name anywhere)
    _, misses, _, path, _ = _run(tmp_path, pkg, other)      # compiled into another root
    assert misses == 1
    folder = shared / Path(path).name
    folder.mkdir(parents=True)
    [index] = Path(path).glob('a.kernel-*.nbi')
    lock_path = folder / index.with_suffix('.lock').name
    with open(lock_path, 'w') as held:
        fcntl.flock(held, fcntl.LOCK_EX)
        env = dict(os.environ, PMSM_NUMBA_CACHE_DIR=str(shared), PYTHONPATH=str(tmp_path))
        waiter = subprocess.Popen([sys.executable, '-c', DRIVER.format(pkg=pkg)], env=env,
                                  cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  text=True)
        try:
            deadline = time.monotonic() + 120
            while not _holds_open(waiter.pid, lock_path) and waiter.poll() is None \
                    and time.monotonic() < deadline:
                time.sleep(0.02)
            assert _holds_open(waiter.pid, lock_path), 'the waiter never reached the lock'
            # "the other process" saves the kernel while the waiter waits for its lock
            for f in Path(path).iterdir():
                if f.suffix in ('.nbi', '.nbc'):
                    shutil.copy2(f, folder / f.name)
        finally:
            fcntl.flock(held, fcntl.LOCK_UN)
        out, err = waiter.communicate(timeout=120)
    assert waiter.returncode == 0, err[-3000:]
    val, misses, hits, _ = out.split()
    assert (float(val), int(misses), int(hits)) == (3.0, 0, 1)   # loaded, not compiled


def test_prune_keeps_the_most_recently_used_versions(monkeypatch, tmp_path):
    monkeypatch.setenv(jit.ENV_CACHE_DIR, str(tmp_path))
    for i in range(5):
        d = tmp_path / f'pmsm_x.mod-{i:016x}'
        d.mkdir()
        os.utime(d, (1000.0 + i, 1000.0 + i))
    (tmp_path / 'pmsm_y.mod-0000000000000000').mkdir()
    (tmp_path / 'not-a-version').mkdir()
    removed = jit.prune(keep=2)
    assert sorted(d.name for d in removed) == [f'pmsm_x.mod-{i:016x}' for i in range(3)]
    assert sorted(d.name for d in tmp_path.iterdir()) == [
        'not-a-version', 'pmsm_x.mod-0000000000000003', 'pmsm_x.mod-0000000000000004',
        'pmsm_y.mod-0000000000000000']


def test_cache_option_is_refused():
    with pytest.raises(TypeError, match='always on'):
        jit.njit(cache=True)
