"""Benchmark harness: ``make bench`` (all groups) or ``make bench BENCH_ARGS='plant controller'``.

Each group is a module ``bench/bench_<group>.py`` with ``run() -> dict`` returning
``{NAME: {'value': number, 'unit': text, 'note': text}}``, and optionally ``complete() ->
bool`` (False when its environment narrowed the run: the group's other figures are kept; a
complete run replaces all of the group's figures, dropping those it no longer gives).
Figures are measured side by side with their baselines in the same run. Results are merged
into ``bench/results.json`` (``{"figures": {...}, "machine": {...}}``) under a file lock
(``benchkit.write_results``), so groups can be refreshed one at a time, the whole table is
printed, and the README's table is rewritten from the file (bench/readme_table.py). What the
groups share (timers, a process's CPU, starting and stopping processes, figures) is
``bench/benchkit.py``.
"""

from __future__ import annotations

import importlib.util
import math
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from benchkit import write_results  # noqa: E402


def groups() -> list[str]:
    return sorted(p.stem.removeprefix('bench_') for p in HERE.glob('bench_*.py'))


def load(group: str):
    spec = importlib.util.spec_from_file_location(f'bench_{group}', HERE / f'bench_{group}.py')
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def fmt(v) -> str:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return str(v)
    if v == 0 or not math.isfinite(v):
        return str(v)
    a = abs(v)
    if a >= 1e5 or a < 1e-3:
        return f'{v:.3g}'
    return f'{v:.4g}'


def table(figs: dict) -> str:
    w = max((len(k) for k in figs), default=10)
    lines = [f'{"figure":<{w}}  {"value":>12}  {"unit":<10}  note']
    for k, f in figs.items():
        lines.append(f'{k:<{w}}  {fmt(f["value"]):>12}  {f.get("unit", ""):<10}  '
                     f'{f.get("note", "")}')
    return '\n'.join(lines)


def main(argv: list[str]) -> int:
    chosen = argv or groups()
    unknown = sorted(set(chosen) - set(groups()))
    if unknown:
        print(f'bench: unknown group(s) {unknown}; have {groups()}', file=sys.stderr)
        return 2
    failed = []
    data = None
    for g in chosen:
        print(f'bench: {g} ...', file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        try:
            mod = load(g)
            figs = mod.run()
            # a run narrowed by its environment (fewer loops, no baseline) keeps the figures
            # it did not measure again; a full run replaces the group's figures
            complete = bool(getattr(mod, 'complete', lambda: True)())
            for k, f in figs.items():
                if set(f) - {'value', 'unit', 'note'} or 'value' not in f:
                    raise ValueError(f'bench {g}: figure {k} must be {{value, unit, note}}')
        except Exception as exc:  # noqa: BLE001 - one group's failure keeps the others' figures
            import traceback

            traceback.print_exc()
            print(f'bench: {g} FAILED: {type(exc).__name__}: {exc}', file=sys.stderr)
            failed.append(g)
            continue
        # written group by group: a later group's failure loses nothing measured before it
        data = write_results(figs, {k: g for k in figs}, complete)
        print(f'bench: {g} done in {time.perf_counter() - t0:.1f} s', file=sys.stderr)
    if data is not None:
        print(table(data['figures']))
        import readme_table

        readme_table.update()       # the README's table is results.json (bench/readme_table.py)
    if failed:
        print(f'bench: failed group(s): {", ".join(failed)}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
