"""Argument syntax shared by every ``pmsm`` subcommand.

Lists: one argument, comma-separated, for every list option of every command (one argparse
type, :func:`comma_list`)::

    --num 2.5e5 --den 1,40,900     --gains 0.1,5,0.001     --tests 1,2,3

(a list that starts with a negative number needs ``=``: ``--num=-1,2``). Malformed lists are
argparse errors (exit code 2).

The drive profile: ``--profile NAME|PATH`` (:func:`add_profile_argument`) on every command that
runs the loop, tunes or reports. ``pmsm`` reads it before any module reads the profile and sets
``$PMSM_PROFILE`` for itself and every process it starts (``pmsm_bringup.cli.select_profile``),
so the whole graph runs on the one profile.

Parameter overrides of a graph node: ``--set NODE.PARAM=VALUE`` (repeatable), the value parsed
as YAML (:func:`parse_sets`).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Collection
from typing import Any

import yaml

from ..graph import GraphError

__all__ = ['comma_list', 'parse_sets', 'add_profile_argument', 'add_network_argument']


def add_network_argument(parser: argparse.ArgumentParser) -> None:
    """``--network``: let the graph be discovered on the subnet (read by ``pmsm`` first)."""
    parser.add_argument(
        '--network', action='store_true',
        help='discovery across the subnet (default: this machine only, on a ROS domain of '
             "the machine's own; $ROS_AUTOMATIC_DISCOVERY_RANGE / $ROS_DOMAIN_ID win)")


def add_profile_argument(parser: argparse.ArgumentParser) -> None:
    """``--profile NAME|PATH``: the drive profile of the whole run (read by ``pmsm`` first)."""
    from pmsm_common.drive import DRIVE, profile_names
    parser.add_argument(
        '--profile', metavar='NAME|PATH', default=DRIVE.name,
        help=f'drive profile: {", ".join(profile_names())} or a .yaml path; sets '
             f'$PMSM_PROFILE for every process started (default: {DRIVE.name})')


def comma_list(item: Callable[[str], Any] = float, *, length: int | None = None,
               minimum: float | None = None, choices: Collection | None = None,
               what: str = 'numbers') -> Callable[[str], list]:
    """An argparse ``type`` for a comma-separated list (``'1,40,900'`` -> ``[1.0, 40.0, 900.0]``).

    Parameters
    ----------
    item : callable
        Converts one element (``float``, ``int``, ``str``); floats must be finite.
    length : int, optional
        Required number of elements.
    minimum : float, optional
        Smallest allowed value.
    choices : collection, optional
        Allowed values.
    what : str
        How the elements are named in the error message (``'gains KP,KI,KD'``).
    """
    def parse(text: str) -> list:
        parts = [p.strip() for p in str(text).split(',')]
        n = f'{length} ' if length is not None else ''
        syntax = f'{text!r}: expected {n}comma-separated {what}'
        if any(p == '' for p in parts):
            raise argparse.ArgumentTypeError(syntax)
        try:
            vals = [item(p) for p in parts]
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(syntax) from None
        if length is not None and len(vals) != length:
            raise argparse.ArgumentTypeError(syntax)
        if any(isinstance(v, float) and not math.isfinite(v) for v in vals):
            raise argparse.ArgumentTypeError(f'{text!r}: {what} must be finite')
        if minimum is not None and any(v < minimum for v in vals):
            raise argparse.ArgumentTypeError(f'{text!r}: {what} must be >= {minimum:g}')
        if choices is not None and any(v not in choices for v in vals):
            allowed = ', '.join(str(c) for c in choices)
            raise argparse.ArgumentTypeError(f'{text!r}: {what} must be among {allowed}')
        return vals

    parse.__name__ = 'comma_list'
    return parse


def parse_sets(items: list[str] | None) -> dict:
    """``['node.param=value', ...]`` -> ``{node: {param: value}}`` (values parsed as YAML).

    Raises
    ------
    GraphError
        An item that is not ``NODE.PARAM=VALUE``.
    """
    out: dict = {}
    for it in items or []:
        key, sep, val = it.partition('=')
        node, dot, param = key.partition('.')
        if not sep or not dot or not node or not param:
            raise GraphError(f'--set {it!r}: expected NODE.PARAM=VALUE')
        try:
            out.setdefault(node, {})[param] = yaml.safe_load(val)
        except yaml.YAMLError:
            raise GraphError(f'--set {it!r}: the value is not valid YAML') from None
    return out
