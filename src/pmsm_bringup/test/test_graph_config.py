"""config/graph.yaml, the node argv built from it, and the ROS 2 launch files."""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

import pytest
import yaml
from pmsm_bringup.graph import GraphError, graph_nodes, load_graph_config, node_specs, ros_argv

PKG = Path(__file__).resolve().parents[1]
SRC = PKG.parent


def _console_scripts(pkg: str) -> set[str]:
    text = (SRC / pkg / 'setup.py').read_text()
    return set(re.findall(r"'(\w+) = [\w.]+:main'", text))


def test_every_node_is_a_declared_executable_with_its_config():
    cfg = load_graph_config()
    assert cfg.namespace == '/pmsm'
    for name, e in {**cfg.nodes, cfg.recorder['name']: cfg.recorder,
                    cfg.view['name']: cfg.view, cfg.watch_name: cfg.watch}.items():
        assert e['executable'] in _console_scripts(e['package']), name
        assert (PKG / 'config' / e['config']).is_file(), e['config']
        data = yaml.safe_load((PKG / 'config' / e['config']).read_text())
        assert f'/**/{name}' in data, f'{e["config"]} must be keyed /**/{name}'
    for srv in cfg.services:
        assert srv.split('/')[0] in cfg.nodes


def test_argv_lockstep_and_overrides(tmp_path):
    cfg = load_graph_config()
    specs = {s.name: s for s in node_specs(cfg, tmp_path, clock='lockstep',
                                           overrides={'acs_tuner': {'acs.seed': 3}})}
    assert set(specs) == {'sim_plant', 'fstpid_controller', 'identification', 'acs_tuner'}
    argv = ros_argv(specs['sim_plant'])
    assert argv[1:6] == ['--ros-args', '-r', '__ns:=/pmsm', '-r', '__node:=sim_plant']
    files = [argv[i + 1] for i, a in enumerate(argv) if a == '--params-file']
    assert files[0].endswith('common.yaml') and files[1].endswith('config/sim_plant.yaml')
    over = yaml.safe_load(Path(files[-1]).read_text())
    assert over == {'/**/sim_plant': {'ros__parameters': {'clock': 'lockstep'}}}
    tuner = yaml.safe_load(Path(ros_argv(specs['acs_tuner'])[-1]).read_text())
    assert tuner['/**/acs_tuner']['ros__parameters'] == {'acs.seed': 3}
    hw = {s.name: s for s in node_specs(cfg, tmp_path / 'hw', hardware=True)}
    assert 'daq_bridge' in hw and 'sim_plant' not in hw
    # the drive in speed mode takes the load up itself: none of it in the tuner's model
    tuner = yaml.safe_load(Path(hw['acs_tuner'].params_files[-1]).read_text())
    assert tuner['/**/acs_tuner']['ros__parameters'] == {'loop.volts_per_newton_metre': 0.0}
    sim = {s.name: s for s in node_specs(cfg, tmp_path / 'sim', clock='wall')}
    assert not any('acs_tuner.overrides' in str(f) for f in sim['acs_tuner'].params_files)
    with_rec = {s.name for s in node_specs(cfg, tmp_path, record=tmp_path / 'bag')}
    assert 'recorder' in with_rec and 'view' not in with_rec
    view = {s.name: s for s in node_specs(cfg, tmp_path, view=True,
                                          overrides={'view': {'port': 0}})}
    assert set(view) == set(specs) | {'view'}
    files = [Path(f) for f in view['view'].params_files]
    assert files[1].name == 'view.yaml'
    assert view['view'].nice > 0            # yields the CPU to the loop, needs no privilege
    assert yaml.safe_load(files[-1].read_text()) == {'/**/view': {'ros__parameters':
                                                                  {'port': 0}}}
    watch = {s.name: s for s in node_specs(cfg, tmp_path, watch=True)}
    assert set(watch) == set(specs) | {'drift_watch'}
    assert Path(watch['drift_watch'].params_files[1]).name == 'drift_watch.yaml'
    with pytest.raises(GraphError, match='unknown clock'):
        node_specs(cfg, tmp_path, clock='fast')


@pytest.mark.graph
def test_override_file_wins_over_the_node_config(procs, tmp_path):
    """rcl ranks a node-specific key above ``-p``: the override file is what makes the
    launcher's lockstep setting stick against config/sim_plant.yaml's ``clock: wall``."""
    cfg = load_graph_config()
    spec = next(s for s in node_specs(cfg, tmp_path, clock='lockstep') if s.name == 'sim_plant')
    argv = ros_argv(spec)
    p = procs.start([argv[0], *argv[1:], '-p', 'paused:=true'], name='sim_plant')
    assert p.wait_for(r'clock=\w+', 60), p.output()
    assert 'clock=lockstep' in p.output()


@pytest.mark.parametrize('name', ['sim.launch.py', 'hardware.launch.py',
                                  'pmsm_graph_launch.py'])
def test_launch_files_parse(name):
    tree = ast.parse((PKG / 'launch' / name).read_text())
    funcs = {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
    assert 'generate_launch_description' in funcs or 'graph_description' in funcs


def test_launch_files_run_when_launch_ros_is_installed():
    pytest.importorskip('launch_ros', reason='launch_ros is not on PyPI: ROS 2 installs only')
    sys.path.insert(0, str(PKG / 'launch'))
    import pmsm_graph_launch

    assert pmsm_graph_launch.graph_description(False).entities


def test_launch_files_and_launcher_share_one_parameter_layering(tmp_path):
    """launch/pmsm_graph_launch.py takes the nodes and their parameter files from
    pmsm_bringup.graph.graph_nodes, the function node_specs (pmsm launch) builds on."""
    tree = ast.parse((PKG / 'launch' / 'pmsm_graph_launch.py').read_text())
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
                and n.module == 'pmsm_bringup.graph' for a in n.names}
    assert 'graph_nodes' in imported
    called = {n.func.id for n in ast.walk(tree) if isinstance(n, ast.Call)
              and isinstance(n.func, ast.Name)}
    assert 'graph_nodes' in called
    assert 'yaml' not in {a.name for n in ast.walk(tree) if isinstance(n, ast.Import)
                          for a in n.names}
    cfg = load_graph_config()
    nodes = graph_nodes(cfg, tmp_path / 'a', clock='wall', record=tmp_path / 'bag')
    specs = node_specs(cfg, tmp_path / 'b', clock='wall', record=tmp_path / 'bag')
    assert [n.name for n in nodes] == [s.name for s in specs]
    for n, s in zip(nodes, specs, strict=True):
        assert [f.name for f in n.params_files] == [f.name for f in s.params_files]
        assert [yaml.safe_load(f.read_text()) for f in n.params_files] == \
            [yaml.safe_load(f.read_text()) for f in s.params_files]
    rec = next(n for n in nodes if n.name == 'recorder')
    assert rec.package == 'pmsm_bags'
    over = yaml.safe_load(rec.params_files[-1].read_text())
    assert over['/**/recorder']['ros__parameters']['output'] == str(tmp_path / 'bag')
    launch_args = {n.args[0].value for n in ast.walk(tree) if isinstance(n, ast.Call)
                   and getattr(n.func, 'id', '') == 'DeclareLaunchArgument'}
    assert {'clock', 'record', 'view', 'drift_watch'} <= launch_args
    passed = {k.arg for n in ast.walk(tree) if isinstance(n, ast.Call)
              and getattr(n.func, 'id', '') == 'graph_nodes' for k in n.keywords}
    assert {'clock', 'hardware', 'record', 'view', 'watch'} <= passed
    node_kw = {k.arg for n in ast.walk(tree) if isinstance(n, ast.Call)
               and getattr(n.func, 'id', '') == 'Node' for k in n.keywords}
    assert 'prefix' in node_kw              # the view's positive nice, as pmsm launch gives it
    plant = next(n for n in nodes if n.name == 'sim_plant')
    assert yaml.safe_load(plant.params_files[-1].read_text()) == \
        {'/**/sim_plant': {'ros__parameters': {'clock': 'wall'}}}
