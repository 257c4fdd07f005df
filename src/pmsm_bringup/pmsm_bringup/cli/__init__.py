"""The ``pmsm`` command: one entry point, one module per subcommand.

Each subcommand module (``pmsm_bringup.cli.<name>``) defines ``add_<name>_arguments(parser)``
(or ``add_arguments``) and ``run_<name>(args) -> int`` (or ``run``): argument parsing and
output around library functions (:mod:`pmsm_bringup.graph`, :mod:`pmsm_bringup.experiments`,
:mod:`pmsm_bags`, the cores of the other packages); list options share one syntax
(:mod:`pmsm_bringup.cli.args`). Modules are imported only when their subcommand is chosen, so
``pmsm --help`` and light subcommands stay fast.

Exit codes: 0 success, 1 a check that ran and failed (e.g. replay-check mismatch), 2 bad input
(missing or malformed file, bad arguments), 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import sys

from pmsm_common.dds import private_graph, security_available, use_profile

# Subcommands that start node processes: they say once which domain and discovery range the
# graph uses, and whether DDS security is available.
STARTS_GRAPH = frozenset({'demo', 'launch', 'experiment', 'make-bags'})

# name -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    'demo': ('pmsm_bringup.cli.demo', 'identify, tune, run Tests 1-3 and write the report'),
    'launch': ('pmsm_bringup.cli.launch', 'start the node graph (every node its own process)'),
    'experiment': ('pmsm_bringup.cli.experiment', 'run one of the paper tests on the graph'),
    'identify': ('pmsm_bringup.cli.identify', 'identify the drive model from a recorded bag'),
    'tune': ('pmsm_bringup.cli.tune', 'ACS-tune PID gains for a model, offline'),
    'replay-check': ('pmsm_bringup.cli.bag', 'replay a bag through the controller law'),
    'metrics': ('pmsm_bringup.cli.bag', 'step metrics of a recorded run'),
    'bag-recover': ('pmsm_bringup.cli.bag', 'rebuild a bag from a recorder killed mid-run'),
    'call': ('pmsm_bringup.cli.call', 'call a Trigger service of the running graph'),
    'param': ('pmsm_bringup.cli.call', 'get or set (atomically) parameters of a running node'),
    'report': ('pmsm_bringup.cli.report', 'write the report of a run folder'),
    'margins': ('pmsm_bringup.cli.report', "margins and stability of a PID loop at the "
                "profile's rate and I/O delay"),
    'make-bags': ('pmsm_bringup.cli.make_bags', 'regenerate the reference bags (bags/)'),
    'selftune': ('pmsm_bringup.cli.selftune', 'FSTOPID against a fixed PID on changed inertia '
                 'and load: tuned on one set, judged on a held-out one, offline'),
}


def profile_from_argv(argv: list[str]) -> str | None:
    """The value of ``--profile`` in ``argv`` (``--profile X`` or ``--profile=X``), else None."""
    for i, a in enumerate(argv):
        if a == '--':
            break
        if a == '--profile' and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith('--profile='):
            return a.partition('=')[2]
    return None


def select_profile(argv: list[str]) -> str | None:
    """Make ``--profile`` of ``argv`` the drive profile of this process and of every process it
    starts: sets ``$PMSM_PROFILE`` before any module reads ``pmsm_common.drive.DRIVE``.

    Returns
    -------
    str or None
        An error line (unknown or invalid profile, or a profile other than the one this process
        already runs on), else None.
    """
    value = profile_from_argv(argv)
    if value is None:
        return None
    if value.endswith(('.yaml', '.yml')) or os.sep in value:
        value = os.path.abspath(value)      # children may run in another directory
    loaded = sys.modules.get('pmsm_common.drive')
    if loaded is None:
        os.environ['PMSM_PROFILE'] = value
    try:
        from pmsm_common import drive
    except SystemExit as exc:               # drive refuses a bad $PMSM_PROFILE with one line
        return f'--profile: {exc}'
    try:
        wanted = drive.load_profile(value)
    except drive.ProfileError as exc:
        return f'--profile: {exc}'
    if (wanted.name, wanted.path) != (drive.DRIVE.name, drive.DRIVE.path):
        return (f'--profile {value}: this process already runs on the profile '
                f'{drive.DRIVE.name!r}; the profile is chosen once per process '
                f'(set ${drive.PROFILE_ENV})')
    os.environ[drive.PROFILE_ENV] = value
    return None


def _available() -> dict[str, tuple[str, str]]:
    out = {}
    for name, (mod, text) in SUBCOMMANDS.items():
        if importlib.util.find_spec(mod) is not None:
            out[name] = (mod, text)
    return out


def build_parser(selected: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='pmsm', description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    for name, (mod, text) in _available().items():
        p = sub.add_parser(name, help=text, description=text)
        if name == selected:
            module = importlib.import_module(mod)
            add = getattr(module, f'add_{name.replace("-", "_")}_arguments', None)
            (add or module.add_arguments)(p)
            p.set_defaults(_module=module)
    return parser


def entry() -> None:
    """The ``pmsm`` console command: :func:`main`, then out without the interpreter's
    teardown (:func:`pmsm_common.exits.exit_now`): the finalization of numba's and
    matplotlib's modules cost a command that had drawn a figure or compiled a kernel most of
    a second after its work was done (`pmsm report`: 0.84 of the time, median of 8 pairs).
    Every file a command writes is closed by then (``with``, or the bag writer's ``close``),
    and a graph it started is stopped. :func:`main` itself, as tests call it, returns."""
    from pmsm_common.exits import exit_now

    exit_now(main())


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    error = select_profile(argv)
    if error:
        print(f'pmsm: {error}', file=sys.stderr)
        return 2
    selected = next((a for a in argv if not a.startswith('-')), None)
    parser = build_parser(selected)
    args = parser.parse_args(argv)
    if not getattr(args, 'command', None) or not hasattr(args, '_module'):
        parser.print_help()
        return 2
    name = args.command.replace('-', '_')
    run = getattr(args._module, f'run_{name}', None) or args._module.run
    use_profile()       # every node this command starts gets the workspace's Fast DDS profile
    # private by default: localhost discovery on this machine's domain (joins of `pmsm call`
    # and `pmsm param` land on the same domain)
    network = bool(getattr(args, 'network', False))
    line = private_graph(network=network)
    if args.command in STARTS_GRAPH:
        secure = os.environ.get('ROS_SECURITY_ENABLE', '').lower() == 'true'
        have = security_available()
        if secure and have is False:
            print('pmsm: ROS_SECURITY_ENABLE=true, but this install\'s Fast DDS has no DDS '
                  'Security plugins (the PyPI wheels are built without them): refusing to '
                  'start an unsecured graph; see doc/security.md', file=sys.stderr)
            return 2
        sec = {True: 'DDS security available', False: 'DDS security unavailable in this '
               'install (doc/security.md)', None: 'DDS security: no Fast DDS library found'}
        print(f'pmsm: {line}; {sec[have]}', file=sys.stderr)
    try:
        return int(run(args) or 0)
    except KeyboardInterrupt:
        print('pmsm: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
