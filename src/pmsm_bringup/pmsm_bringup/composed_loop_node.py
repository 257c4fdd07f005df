"""Executable ``pmsm_loop``: the plant and the controller composed in one process.

The two nodes are the usual ones, with their usual names, parameters (``config/sim_plant.yaml``,
``config/fstpid_controller.yaml``), services and topics: :class:`~pmsm_daq_bridge.
sim_plant_node.SimPlantNode` (``/pmsm/sim_plant``) and :class:`~pmsm_controller.
fstpid_controller_node.FstpidController` (``/pmsm/fstpid_controller``). What differs is who
drives the period: one dedicated loop thread (the plant's :meth:`run_loop`), as ros2_control's
controller_manager runs read / update / write in one thread::

    each period (wall: on the absolute deadline t0 + n Ts; lockstep: as soon as it can)
        plant:      apply the command of the previous period, step the model, publish speed
        controller: SpeedController.on_sample(stamp, speed) -> u, publish voltage_command
                    and (every state_decimation samples) ~/state
        plant:      take u (checked and clamped like a message); it applies from the next
                    deadline on (wall) or at once (lockstep)

No DDS round trip is in the loop; the topics are still published, so the recorder, the
replay and the other nodes see the same graph. While the controller's mode is ``off`` the
plant takes ``voltage_command`` from the topic as usual (the identification's chirp), and
its watchdog gives 0 V when nothing commands it. In lockstep a flat-out loop waits for its
reliable readers' acknowledgements every few dozen samples, so the recorder keeps up.

The loop thread takes the plant's ``rt.*`` settings (pmsm_common.realtime), and the plant's
``~/status`` carries the deadline accounting of the composed period (the sample, the
controller's answer and the command handed back) with the same keys as a plant of its own,
plus ``loop: composed`` and the ``rt_*`` keys. Both nodes spin on one executor (the plant's
``executor`` parameter) in the main thread: services, parameters, the watchdogs and
``speed_reference``.
"""

from __future__ import annotations

import sys
import threading

from pmsm_common.ros_runtime import run_node, spin
from pmsm_controller.fstpid_controller_node import FstpidController
from pmsm_daq_bridge.sim_plant_node import SimPlantNode

__all__ = ['ComposedLoop', 'main']


class ComposedLoop:
    """The plant and the controller node of one process and the loop thread between them.

    Parameters
    ----------
    plant_name, controller_name : str
        Node names (defaults: the graph's).
    **kwargs
        Forwarded to both nodes (``context``, ``namespace``, ``parameter_overrides``...);
        ``plant_overrides`` / ``controller_overrides``: per-node ``parameter_overrides``.
    """

    def __init__(self, plant_name: str = 'sim_plant',
                 controller_name: str = 'fstpid_controller', plant_overrides=None,
                 controller_overrides=None, **kwargs) -> None:
        self.controller: FstpidController | None = None
        self.plant = SimPlantNode(plant_name, external_loop=True,
                                  command_owner=self._controller_active,
                                  parameter_overrides=plant_overrides or [], **kwargs)
        try:
            self.controller = FstpidController(controller_name, composed=True,
                                               command_sink=self.plant.take_command,
                                               parameter_overrides=controller_overrides or [],
                                               **kwargs)
        except BaseException:
            self.plant.destroy_node()
            raise
        self.thread: threading.Thread | None = None

    @property
    def nodes(self) -> tuple:
        return (self.plant, self.controller)

    def _controller_active(self) -> bool:
        c = self.controller
        return c is not None and c.ctl is not None and c.ctl.active

    def start(self) -> None:
        """Start the loop thread."""
        self.thread = threading.Thread(target=self.plant.run_loop,
                                       args=(self.controller.answer,),
                                       name='pmsm_loop', daemon=True)
        self.thread.start()

    def stop(self) -> None:
        """Stop the loop (the plant applies 0 V) and end both nodes."""
        if not self.plant._stop.is_set():
            self.plant.stop()
        if self.thread is not None:
            self.thread.join(timeout=2.0)
        if self.controller is not None:
            self.controller.destroy_node()
        self.plant.destroy_node()


def main(args: list[str] | None = None) -> int:
    """``pmsm_loop --ros-args -r __ns:=/pmsm --params-file ...`` (no ``__node:=``: it would
    rename both nodes)."""
    holder: dict = {}

    def factory():
        loop = ComposedLoop()
        holder['loop'] = loop
        return loop.plant

    def serve(node, executor, stop) -> None:
        loop = holder['loop']
        executor.add_node(loop.controller)
        loop.start()
        spin(node, executor, stop)

    def finish(node) -> int:
        loop = holder['loop']
        node.stop()                 # the loop thread ends, 0 V applied and said
        loop.controller.destroy_node()
        return 0

    return run_node(factory, 'pmsm_loop', args, serve=serve, finish=finish)


if __name__ == '__main__':
    sys.exit(main())
