"""The pmsm graph on the real drive: ``ros2 launch pmsm_bringup hardware.launch.py
[record:=DIR] [view:=true]``: daq_bridge (NI USB-6008 through nidaqmx) in place of sim_plant,
wall clock; view:=true adds the live view (Foxglove WebSocket server)."""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from pmsm_graph_launch import graph_description  # noqa: E402


def generate_launch_description():
    return graph_description(hardware=True)
