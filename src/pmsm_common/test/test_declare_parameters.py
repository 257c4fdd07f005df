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


FLOATS = ParamSet([
    Param('c7', 10.0, 'a float'),
    Param('num', [1.0, 2.0], 'a float array'),
    Param('ants', 20, 'an integer stays an integer'),
    Param('empty', [0.0], 'a float array'),
])


def _float_node(ros, **overrides):
    from pmsm_common.ros_runtime import declare_parameters

    node = ros.node('decl_f', namespace='/t', parameter_overrides=[
        Parameter(k, value=v) for k, v in overrides.items()])
    return node, declare_parameters(node, FLOATS)


def test_an_integer_in_the_parameter_file_is_the_float_it_stands_for(ros):
    # `--ros-args -p c7:=0` / `pmsm demo --set acs_tuner.cost.c7=0`: rclpy reads an INTEGER
    node, values = _float_node(ros, c7=0, num=[3, 4], ants=7)
    assert values['c7'] == 0.0 and isinstance(values['c7'], float)
    assert values['num'] == [3.0, 4.0] and all(isinstance(x, float) for x in values['num'])
    assert values['ants'] == 7 and isinstance(values['ants'], int)
    assert node.get_parameter('c7').type_ == Parameter.Type.DOUBLE


def test_an_integer_set_later_is_the_float_and_a_float_for_an_integer_still_refused(ros):
    node, values = _float_node(ros)
    (res,) = node.set_parameters([Parameter('c7', value=3)])
    assert res.successful and values['c7'] == 3.0
    (res,) = node.set_parameters([Parameter('empty', value=[1, 2])])
    assert res.successful and values['empty'] == [1.0, 2.0]
    # no rounding the other way: 2.5 is no integer
    (res,) = node.set_parameters([Parameter('ants', value=2.5)])
    assert not res.successful and values['ants'] == 20
