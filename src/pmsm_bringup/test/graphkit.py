"""Helpers of the graph tests: find processes by an environment token in /proc."""

from __future__ import annotations

import re
import time
from pathlib import Path


def marked(token: str) -> list[int]:
    """Pids of live processes whose environment holds the token (zombies excluded)."""
    out = []
    for d in Path('/proc').iterdir():
        if not d.name.isdigit():
            continue
        try:
            if token.encode() not in (d / 'environ').read_bytes():
                continue
            state = (d / 'stat').read_text().rsplit(')', 1)[1].split()[0]
        except OSError:
            continue
        if state != 'Z':
            out.append(int(d.name))
    return out


def wait_gone(token: str, timeout: float) -> list[int]:
    """Wait until no process holds the token; returns those still left."""
    deadline = time.monotonic() + timeout
    left = marked(token)
    while left and time.monotonic() < deadline:
        time.sleep(0.1)  # polling /proc: the processes are not ours to wait on
        left = marked(token)
    return left


def describe(pids: list[int]) -> list[str]:
    """For an assertion message: each process's command line, state, parent, kernel wait
    channel and pending / blocked / caught signals (which one waits on what)."""
    out = []
    for pid in pids:
        d = Path(f'/proc/{pid}')
        try:
            cmd = (d / 'cmdline').read_bytes().replace(b'\0', b' ').decode(errors='replace')
            st = dict(ln.split(':', 1) for ln in (d / 'status').read_text().splitlines()
                      if ':' in ln)
            wchan = (d / 'wchan').read_text()
        except OSError as e:
            out.append(f'{pid}: gone ({e.strerror})')
            continue
        keys = ('State', 'PPid', 'Threads', 'SigPnd', 'ShdPnd', 'SigBlk', 'SigIgn', 'SigCgt')
        out.append(f'{pid}: {cmd[:200]} | wchan {wchan} | '
                   + ' '.join(f'{k}={st.get(k, "?").strip()}' for k in keys))
    return out


def child_pids(output: str) -> dict[str, int]:
    """``name -> pid`` from the launcher's ``started N processes: a[1], b[2]`` line."""
    m = re.search(r'started \d+ processes: (.*)', output)
    assert m, output
    return {n: int(p) for n, p in re.findall(r'(\w+)\[(\d+)\]', m.group(1))}
