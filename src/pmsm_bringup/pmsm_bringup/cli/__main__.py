"""``python -m pmsm_bringup.cli``: the ``pmsm`` command."""

from pmsm_bringup.cli import entry

entry()
