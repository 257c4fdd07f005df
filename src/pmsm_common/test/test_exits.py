"""exit_now: the process ends with its code after what the interpreter would still have done
that matters (other threads finished, the exit handlers, the output flushed)."""

import subprocess
import sys
import textwrap


def _run(body: str, tmp_path) -> subprocess.CompletedProcess:
    code = textwrap.dedent(body)
    return subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          cwd=tmp_path, timeout=60)


def test_the_code_the_output_the_threads_and_the_exit_handlers(tmp_path):
    r = _run('''
        import atexit, sys, threading, time
        from concurrent.futures import ThreadPoolExecutor
        from pathlib import Path
        from pmsm_common.exits import exit_now

        def slow(name):
            time.sleep(0.3)
            Path(name).write_text('done')

        threading.Thread(target=slow, args=('thread.txt',)).start()
        pool = ThreadPoolExecutor(1)
        pool.submit(slow, 'pool.txt')
        idle = ThreadPoolExecutor(1)
        idle.submit(lambda: None).result()          # an idle worker: must not hold the exit
        atexit.register(lambda: Path('atexit.txt').write_text('ran'))
        print('to stdout', end='')                  # buffered, no newline
        sys.stderr.write('to stderr')
        exit_now(3)
        ''', tmp_path)
    assert r.returncode == 3, r.stderr
    assert r.stdout == 'to stdout' and r.stderr == 'to stderr'
    for name in ('thread.txt', 'pool.txt'):
        assert (tmp_path / name).read_text() == 'done'
    assert (tmp_path / 'atexit.txt').read_text() == 'ran'


def test_none_is_zero(tmp_path):
    r = _run('from pmsm_common.exits import exit_now; exit_now(None)', tmp_path)
    assert r.returncode == 0 and r.stderr == ''
