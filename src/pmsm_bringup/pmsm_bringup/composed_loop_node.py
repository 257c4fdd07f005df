"""Executable ``pmsm_loop``: the plant and the controller composed in one process.

``pmsm_loop`` composes ``sim_plant``; ``pmsm_loop --plant daq_bridge`` composes the DAQ bridge
of the real drive (its own loop thread, on its absolute deadlines, calls the controller's law
right after each read and writes the command at the next period; ``graph.composed.loop.
hardware``, ``pmsm launch --hardware --compose loop``).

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

__all__ = ['PLANTS', 'ComposedLoop', 'main']

PLANTS = ('sim_plant', 'daq_bridge')
"""The plant-side nodes a composed loop can hold (``--plant``)."""


class ComposedLoop:
    """The plant and the controller node of one process and the loop thread between them.

    Parameters
    ----------
    plant_name, controller_name : str
        Node names (defaults: the graph's; the plant's defaults to ``plant``).
    plant : {'sim_plant', 'daq_bridge'}
        The plant side: the simulated drive, or the bridge to the real one.
    **kwargs
        Forwarded to both nodes (``context``, ``namespace``, ``parameter_overrides``...);
        ``plant_overrides`` / ``controller_overrides``: per-node ``parameter_overrides``.
    """

    def __init__(self, plant_name: str | None = None,
                 controller_name: str = 'fstpid_controller', plant_overrides=None,
                 controller_overrides=None, plant: str = 'sim_plant', **kwargs) -> None:
        if plant not in PLANTS:
            raise ValueError(f'--plant {plant!r}: one of {", ".join(PLANTS)}')
        self.controller: FstpidController | None = None
        self.kind = plant
        if plant == 'daq_bridge':
            from pmsm_daq_bridge.daq_bridge_node import DaqBridgeNode

            # its own loop thread (started by start()) calls the law after each read
            self.plant = DaqBridgeNode(plant_name or plant, start=False, answer=self._answer,
                                       command_owner=self._controller_active,
                                       parameter_overrides=plant_overrides or [], **kwargs)
        else:
            self.plant = SimPlantNode(plant_name or plant, external_loop=True,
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

    def _answer(self, stamp: float, speed: float) -> float | None:
        c = self.controller
        return None if c is None else c.answer(stamp, speed)

    def start(self) -> None:
        """Start the loop thread."""
        if self.kind == 'daq_bridge':
            self.plant.start_loop()
            self.thread = self.plant._thread
            return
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


def _plant_arg(argv: list[str]) -> tuple[str, list[str]]:
    """(``--plant`` value, default sim_plant; the arguments without it) of the arguments
    before ``--ros-args``."""
    plant, out, i = 'sim_plant', [], 0
    end = argv.index('--ros-args') if '--ros-args' in argv else len(argv)
    while i < len(argv):
        a = argv[i]
        if i < end and a == '--plant' and i + 1 < end:
            plant = argv[i + 1]
            i += 2
            continue
        if i < end and a.startswith('--plant='):
            plant = a.split('=', 1)[1]
            i += 1
            continue
        out.append(a)
        i += 1
    return plant, out


def main(args: list[str] | None = None) -> int:
    """``pmsm_loop [--plant sim_plant|daq_bridge] --ros-args -r __ns:=/pmsm --params-file ...``
    (no ``__node:=``: it would rename both nodes)."""
    plant, args = _plant_arg(list(sys.argv if args is None else args))
    if plant not in PLANTS:
        print(f'pmsm_loop: --plant {plant!r}: one of {", ".join(PLANTS)}', file=sys.stderr)
        return 2
    holder: dict = {}
    startup_errors: tuple = ()
    if plant == 'daq_bridge':
        from pmsm_daq_bridge.backends import BackendUnavailable

        startup_errors = (BackendUnavailable,)

    def factory():
        loop = ComposedLoop(plant=plant)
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

    from pmsm_common.exits import exit_now

    exit_now(run_node(factory, 'pmsm_loop', args, startup_errors, serve=serve, finish=finish))


if __name__ == '__main__':
    sys.exit(main())
