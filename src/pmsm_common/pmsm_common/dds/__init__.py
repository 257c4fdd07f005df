"""The Fast DDS profile of every pmsm process (no rclpy here: the ``pmsm`` command uses it too).

:data:`PROFILE` sends user traffic (topics, services) over UDPv4 only, never over Fast DDS's
shared-memory transport: that transport guards each receiving port with a mutex in shared
memory, a process SIGKILLed while holding it leaves it locked, and every publish to that
process then blocks 1 s (Fast DDS's lock timeout) inside ``rcl_publish``, which rclpy calls
with the GIL held: the survivor stalls, its watchdog with it. The XML file says more.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ['PROFILE', 'ENV', 'RANGE_ENV', 'DOMAIN_ENV', 'use_profile', 'machine_domain_id',
           'private_graph', 'security_available']

PROFILE = Path(__file__).resolve().parent / 'fastdds_udp_user_traffic.xml'
ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'


def use_profile() -> str:
    """Point Fast DDS at :data:`PROFILE` unless the user chose a profile file already (a set,
    non-empty ``FASTRTPS_DEFAULT_PROFILES_FILE``). Call before the first ROS participant is
    created (``rclpy.init`` and the first node), or before starting node processes. Returns
    the profile file in force."""
    if not os.environ.get(ENV):
        os.environ[ENV] = str(PROFILE)
    return os.environ[ENV]


RANGE_ENV = 'ROS_AUTOMATIC_DISCOVERY_RANGE'
DOMAIN_ENV = 'ROS_DOMAIN_ID'


def machine_domain_id() -> int:
    """A ROS domain id of this machine's own, 1..100: from ``/etc/machine-id`` (systemd's
    stable per-installation id), else the host name. Two benches on one network get different
    domains unless their ids collide (1 in 100); domain 0, ROS's default, is never chosen."""
    import hashlib
    import socket
    try:
        seed = Path('/etc/machine-id').read_text().strip()
    except OSError:
        seed = ''
    seed = seed or socket.gethostname()
    return 1 + int(hashlib.sha256(seed.encode()).hexdigest()[:8], 16) % 100


def private_graph(network: bool = False, env: dict | None = None) -> str:
    """Keep the graph on this machine unless asked otherwise; returns the line to log once.

    Sets, in ``env`` (default ``os.environ``) and where the user has not set them:
    ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (``SUBNET`` with ``network``) and
    ``ROS_DOMAIN_ID`` = :func:`machine_domain_id`. Values the user set are kept (an explicit
    choice) and named as such in the line. Call before the first participant is created and
    before starting node processes.
    """
    e = os.environ if env is None else env
    said = []
    if e.get(RANGE_ENV):
        rng = e[RANGE_ENV]
        said.append(f'discovery {rng} (from ${RANGE_ENV})')
    else:
        rng = 'SUBNET' if network else 'LOCALHOST'
        e[RANGE_ENV] = rng
        said.append(f'discovery {rng}' + (' (--network)' if network else ''))
    if e.get(DOMAIN_ENV):
        said.insert(0, f'ROS domain {e[DOMAIN_ENV]} (from ${DOMAIN_ENV})')
    else:
        e[DOMAIN_ENV] = str(machine_domain_id())
        said.insert(0, f'ROS domain {e[DOMAIN_ENV]} (this machine\'s, from /etc/machine-id)')
    reach = {'LOCALHOST': 'only this machine can reach the graph',
             'SUBNET': 'every host of the subnet on this domain can reach the graph',
             'SYSTEM_DEFAULT': "the middleware's default reach",
             'OFF': 'no discovery: nodes see no peers'}.get(rng.upper(), '')
    return 'graph on ' + ', '.join(said) + (f': {reach}' if reach else '')


def security_available() -> bool | None:
    """Whether the Fast DDS library in use has the DDS Security plugins (authentication
    PKI-DH, access control, cryptography AES-GCM-GMAC): True, False, or None when no library
    was found. The PyPI wheels are built without them."""
    import glob
    import sys
    dirs = [os.path.join(sys.prefix, 'lib')]
    dirs += [d for d in os.environ.get('LD_LIBRARY_PATH', '').split(os.pathsep) if d]
    dirs += [os.path.join(p, 'lib') for p in os.environ.get('AMENT_PREFIX_PATH', '').split(
        os.pathsep) if p]
    libs = []
    for d in dict.fromkeys(dirs):
        for name in ('libfastdds.so*', 'libfastrtps.so*'):
            libs += [f for f in glob.glob(os.path.join(d, name)) if not os.path.islink(f)]
    if not libs:
        return None
    for lib in libs:
        try:
            data = Path(lib).read_bytes()
        except OSError:
            continue
        if b'DDS:Auth:PKI-DH' in data and b'DDS:Access:Permissions' in data:
            return True
    return False
