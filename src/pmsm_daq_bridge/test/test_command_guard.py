"""Command guard: NaN rejection, clamping, watchdog."""

from __future__ import annotations

import math

import pytest
from pmsm_daq_bridge.command_guard import ACCEPTED, CLAMPED, REJECTED, CommandGuard


def test_accept_clamp_reject():
    g = CommandGuard(0.0, 5.0, 0.1)
    assert g.submit(2.0, 0.0) == ACCEPTED
    assert g.output(0.05) == (2.0, None)
    assert g.submit(math.nan, 0.06) == REJECTED
    assert g.submit(math.inf, 0.06) == REJECTED
    assert g.output(0.07) == (2.0, None)  # last valid held
    assert g.submit(7.0, 0.08) == CLAMPED
    assert g.output(0.09)[0] == 5.0
    assert g.submit(-3.0, 0.09) == CLAMPED
    assert g.output(0.1)[0] == 0.0
    c = g.counters
    assert (c.accepted, c.clamped, c.rejected) == (1, 2, 2)


def test_watchdog_events():
    g = CommandGuard(0.0, 5.0, 0.1)
    g.reset(0.0)
    assert g.output(0.05) == (0.0, None)            # no command yet: safe voltage
    assert g.output(0.11) == (0.0, 'stale')         # none within the timeout: warn once
    assert g.output(0.2) == (0.0, None)
    g.submit(3.0, 0.3)
    assert g.output(0.31) == (3.0, 'resumed')
    assert g.output(0.39) == (3.0, None)
    assert g.output(0.41) == (0.0, 'stale')         # commands stopped
    assert g.counters.stale_events == 2
    g.submit(math.nan, 0.45)                         # a rejected command does not feed it
    assert g.output(0.46) == (0.0, None)


def test_safe_voltage_inside_range():
    assert CommandGuard(1.0, 5.0, 0.1).safe == 1.0
    assert CommandGuard(-5.0, 5.0, 0.1).safe == 0.0


@pytest.mark.parametrize('args', [(5.0, 0.0, 0.1), (0.0, math.nan, 0.1), (0.0, 5.0, 0.0)])
def test_bad_construction(args):
    with pytest.raises(ValueError):
        CommandGuard(*args)


def test_block_holds_safe_and_needs_a_new_command():
    g = CommandGuard(0.0, 5.0, 0.1)
    g.submit(3.0, 0.0)
    assert g.output(0.01) == (3.0, None)
    g.block('foreign publisher /x/rogue')
    g.submit(4.0, 0.02)                  # whoever sent it, the output stays safe
    assert g.output(0.03) == (0.0, None)
    assert g.counters.blocked_events == 1
    g.block('still')                     # a block that goes on is one event
    assert g.counters.blocked_events == 1
    g.unblock(0.04)
    assert g.blocked is None
    assert g.output(0.05) == (0.0, None)  # the 4 V of the block is not applied
    g.submit(2.0, 0.06)
    assert g.output(0.07) == (2.0, None)
    g.unblock(0.08)                      # not blocked: nothing changes
    assert g.output(0.09) == (2.0, None)


def test_a_block_during_the_watchdogs_0v_ends_with_resumed():
    g = CommandGuard(0.0, 5.0, 0.1)
    g.reset(0.0)
    g.submit(2.0, 0.0)
    assert g.output(0.05) == (2.0, None)
    assert g.output(0.2) == (0.0, 'stale')
    g.block('foreign publisher')
    assert g.output(0.3) == (0.0, None)
    g.unblock(0.4)
    assert g.output(0.45) == (0.0, None) and g.stale      # no command yet: still waiting
    g.submit(1.5, 0.46)
    assert g.output(0.47) == (1.5, 'resumed')
