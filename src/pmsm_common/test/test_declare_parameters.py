"""declare_parameters on a real node: a word YAML reads as a bool (``off``, ``on``) reaches a
string parameter that has it as a choice as that word, from a parameter file and from a set."""

from __future__ import annotations

import pytest
from pmsm_common.params import Param, ParamSet
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.parameter import Parameter

PSET = ParamSet([
    Param('retune', 'propose', 'off | propose | apply', choices=('off', 'propose', 'apply')),
    Param('mode', 'pid', 'off | pid', choices=('off', 'pid')),
    Param('name', 'x', 'free text'),
    Param('flag', False, 'a bool stays a bool'),
])


def _node(ros, **overrides):
    from pmsm_common.ros_runtime import declare_parameters

    node = ros.node('decl', namespace='/t', parameter_overrides=[
        Parameter(k, value=v) for k, v in overrides.items()])
    return node, declare_parameters(node, PSET)


def test_a_yaml_off_in_the_parameter_file_is_the_word_off(ros):
    node, values = _node(ros, retune=False, mode=False, flag=True)
    assert values['retune'] == 'off' and values['mode'] == 'off' and values['flag'] is True
    assert node.get_parameter('retune').value == 'off'


def test_a_yaml_bool_set_later_is_the_word_where_it_is_a_choice(ros):
    node, values = _node(ros)
    (res,) = node.set_parameters([Parameter('retune', value=False)])
    assert res.successful and values['retune'] == 'off'
    # 'on' is no choice of retune: the bool is refused as a bool, with the reason
    (res,) = node.set_parameters([Parameter('retune', value=True)])
    assert not res.successful and values['retune'] == 'off'
    (res,) = node.set_parameters([Parameter('flag', value=True)])
    assert res.successful and values['flag'] is True


def test_a_bool_for_a_string_without_such_a_choice_is_still_refused(ros):
    with pytest.raises(InvalidParameterTypeException):
        _node(ros, name=False)
