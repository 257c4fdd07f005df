"""Deferred imports (pmsm_common.deferred): a stand-in until the first attribute read."""

from __future__ import annotations

import subprocess
import sys

CHECK = '''
import sys
import pmsm_common.deferred as d
assert 'xml.dom.minidom' not in sys.modules
d.defer('xml.dom.minidom', 'no_such_module_here')
stand_in = sys.modules['xml.dom.minidom']
assert d.is_deferred('xml.dom.minidom') and 'no_such_module_here' not in sys.modules
import xml.dom.minidom
assert xml.dom.minidom is stand_in and d.is_deferred('xml.dom.minidom')
from xml.dom.minidom import parseString     # the first read imports the real module
assert not d.is_deferred('xml.dom.minidom')
real = sys.modules['xml.dom.minidom']
assert real is not stand_in and type(real).__name__ == 'module'
assert stand_in.parseString is real.parseString is parseString
print('ok')
'''


def test_a_stand_in_imports_its_module_at_the_first_attribute_read():
    r = subprocess.run([sys.executable, '-c', CHECK], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == 'ok', r.stderr[-2000:]


THREADS = '''
import sys, threading
import pmsm_common.deferred as d
d.defer('xml.dom.minidom')
import xml.dom.minidom as m
barrier = threading.Barrier(8)
got = []
def use():
    barrier.wait()
    got.append(m.parseString('<a/>').documentElement.tagName)
ts = [threading.Thread(target=use) for _ in range(8)]
[t.start() for t in ts]
[t.join() for t in ts]
print(got.count('a'))
'''


def test_concurrent_first_reads_all_see_the_real_module():
    r = subprocess.run([sys.executable, '-c', THREADS], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == '8', r.stderr[-2000:]


def test_pmsm_common_defers_scipys_large_subpackages():
    code = ('import sys, pmsm_common, pmsm_common.deferred as d; '
            'print(all(d.is_deferred(n) or n in sys.modules and '
            "type(sys.modules[n]).__name__ == 'module' for n in d.DEFERRED), "
            "d.is_deferred('scipy.signal'))")
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.split() == ['True', 'True'], r.stderr[-2000:]

