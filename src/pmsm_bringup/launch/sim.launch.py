"""The pmsm graph on the simulated drive: ``ros2 launch pmsm_bringup sim.launch.py
[clock:=lockstep|wall] [record:=DIR] [view:=true]`` (nodes and parameters from
config/graph.yaml and config/<node>.yaml; sim_plant in lockstep by default; view:=true adds the
live view, a Foxglove WebSocket server on ws://127.0.0.1:8765)."""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from pmsm_graph_launch import graph_description  # noqa: E402


def generate_launch_description():
    return graph_description(hardware=False)
