"""A stand-in node for launcher tests: ``standin_node.py [SERVICE ...] [--die-after S]
[--ignore-sigint] --ros-args ...``: a node with std_srvs/Trigger services ``~/SERVICE``."""

from __future__ import annotations

import signal
import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from std_srvs.srv import Trigger


def main() -> None:
    argv = rclpy.utilities.remove_ros_args(sys.argv)[1:]
    die_after = None
    if '--die-after' in argv:
        i = argv.index('--die-after')
        die_after = float(argv[i + 1])
        del argv[i:i + 2]
    stubborn = '--ignore-sigint' in argv
    if stubborn:
        argv.remove('--ignore-sigint')
    if stubborn:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        rclpy.init(args=sys.argv, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    else:
        rclpy.init(args=sys.argv)
    node = Node('standin')
    for s in argv:
        node.create_service(Trigger, f'~/{s}',
                            lambda req, res: setattr(res, 'success', True) or res)
    if die_after is not None:
        node.create_timer(die_after, lambda: sys.exit(3))
    print(f'standin {node.get_fully_qualified_name()} up', flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    # rclpy's SIGINT handler both shuts the context down (spin ends) and chains to Python's
    # (a KeyboardInterrupt): the latter may land after the try above, in its finally, and an
    # uncaught KeyboardInterrupt ends Python by SIGINT (exit -2) instead of 0.
    try:
        main()
    except KeyboardInterrupt:
        pass
