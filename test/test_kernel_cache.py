"""The tuner never runs a stale law: on a COPY of the workspace sources, an edit of
``law_core`` changes the cost ``pmsm tune --evaluate`` reports, and the revert brings the
original cost back, loaded from the cache (pmsm_common.jit) instead of compiled. The tune runs
the serial closed-loop kernel (``--threads 0``; the same module and cache as the default
parallel one, and about half its compile time)."""

from __future__ import annotations

import ast
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / 'src'
VENV_BIN = Path(sys.executable).parent
GAINS = '0.127,6.6,0.00063'
LAW = Path('pmsm_controller') / 'pmsm_controller' / 'law.py'
LINE = '    P = kp2 * (e if b == 1.0 else b * r - y)\n'
EDIT = '    P = 1.25 * kp2 * (e if b == 1.0 else b * r - y)\n'
JITS = {'jit', 'njit', 'vectorize', 'guvectorize', 'cfunc', 'jit_module'}


def _decorators(path: Path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            yield from node.decorator_list


def test_every_kernel_uses_the_source_hash_cache():
    """No numba decorator outside pmsm_common.jit: a plain ``numba.njit(cache=True)`` would
    key its cache on its own file only."""
    own = SRC / 'pmsm_common' / 'pmsm_common' / 'jit.py'
    files = [p for p in [*SRC.rglob('*.py'), *(ROOT / 'bench').rglob('*.py')]
             if p != own and '/test/' not in p.as_posix()]
    bad = []
    for path in files:
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or '').startswith('numba') \
                    and any(a.name in JITS for a in node.names):
                bad.append(f'{path.relative_to(ROOT)}: from {node.module} import ...')
        for d in _decorators(path):
            text = ast.unparse(d)
            if re.match(r'numba\.', text) or 'cache=True' in text:
                bad.append(f'{path.relative_to(ROOT)}: @{text}')
    assert not bad, 'use pmsm_common.jit.njit:\n' + '\n'.join(bad)
    kernels = [p for p in files if any(ast.unparse(d).startswith('njit')
                                       for d in _decorators(p))]
    assert len(kernels) >= 4  # fuzzy, law, closed_loop, acs (and the bench's yardstick)


def _copy_sources(dst: Path) -> list[Path]:
    shutil.copytree(SRC, dst, ignore=shutil.ignore_patterns('__pycache__', '*.egg-info',
                                                            'test', '*.nbi', '*.nbc'))
    return sorted(p.parent for p in dst.glob('*/package.xml'))


def _evaluate(pkgs: list[Path], cwd: Path) -> tuple[float, list[str], list[str]]:
    """``pmsm tune --evaluate`` on the copied packages: (cost, cache folders loaded from,
    cache folders written to)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(map(str, pkgs)), NUMBA_DEBUG_CACHE='1')
    code = ('import sys, pmsm_controller.law as law; '
            'assert law.__file__.startswith(sys.argv[1]), law.__file__; '
            'from pmsm_bringup.cli import main; '
            'sys.exit(main(["tune", "--evaluate", sys.argv[2], "--threads", "0", "--json"]))')
    r = subprocess.run([sys.executable, '-c', code, str(cwd), GAINS], env=env, cwd=cwd,
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, (r.stdout + r.stderr)[-3000:]
    lines = r.stdout.splitlines()
    doc = json.loads(next(x for x in lines if x.startswith('{')))

    def folders(what: str) -> list[str]:
        return sorted({Path(m.group(1)).parent.name
                       for m in (re.match(rf"\[cache\] {what} '(.*)'", x) for x in lines) if m})
    return doc['cost'], folders('data loaded from'), folders('data saved to')


@pytest.mark.slow
def test_an_edit_of_the_law_reaches_the_tuner_and_a_revert_is_loaded(tmp_path):
    copy = tmp_path / 'src'
    pkgs = _copy_sources(copy)
    law = copy / LAW
    text = law.read_text()
    core = text.index('def law_core(')
    assert text.count(LINE) == 1 and text.index(LINE) > core, f'{LAW}: no {LINE.strip()!r}'

    cost0, loaded0, saved0 = _evaluate(pkgs, copy)
    used0 = set(loaded0) | set(saved0)
    assert any(f.startswith('pmsm_acs_tuner.closed_loop-') for f in used0), used0

    law.write_text(text.replace(LINE, EDIT))
    cost1, loaded1, saved1 = _evaluate(pkgs, copy)
    assert cost1 != cost0
    # the closed loop and the law come from folders of the edited sources' hash
    used1 = set(loaded1) | set(saved1)
    for mod in ('pmsm_acs_tuner.closed_loop', 'pmsm_controller.law'):
        assert {f for f in used0 if f.startswith(mod + '-')}.isdisjoint(used1), mod

    law.write_text(text)
    cost2, loaded2, saved2 = _evaluate(pkgs, copy)
    assert cost2 == cost0
    assert saved2 == [] and set(loaded2) == used0, (loaded2, saved2)
