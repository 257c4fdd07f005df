"""A stand-in node for launcher tests: ``standin_node.py [SERVICE ...] [--die-after S]
[--ignore-sigint] --ros-args ...``: a node with std_srvs/Trigger services ``~/SERVICE``."""

from __future__ import annotations

import signal
import sys

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from std_srvs.srv import Trigger


def main() -> None:
    argv = rclpy.utilities.remove_ros_args(sys.argv)[1:]
    die_after = None
    if '--die-after' in argv:
        i = argv.index('--die-after')
        die_after = float(argv[i + 1])
        del argv[i:i + 2]
    stubborn = '--ignore-sigint' in argv
    stop: list[int] = []
    # as the project's nodes do (pmsm_common.ros_runtime): rclpy installs no handler, the
    # signal only asks the loop below to stop. rclpy's own handler shuts the context down and
    # chains to Python's KeyboardInterrupt, which may land after any try that would catch it
    # (seen: exit -2).
    rclpy.init(args=sys.argv, signal_handler_options=SignalHandlerOptions.NO)
    if stubborn:
        argv.remove('--ignore-sigint')
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    else:
        # an inherited SIG_IGN is kept, as Python keeps it: the launcher must restore SIGINT
        for sig in (signal.SIGINT, signal.SIGTERM):
            if signal.getsignal(sig) is not signal.SIG_IGN:
                signal.signal(sig, lambda signum, frame: stop.append(signum))
    node = Node('standin')
    for s in argv:
        node.create_service(Trigger, f'~/{s}',
                            lambda req, res: setattr(res, 'success', True) or res)
    if die_after is not None:
        node.create_timer(die_after, lambda: sys.exit(3))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    print(f'standin {node.get_fully_qualified_name()} up', flush=True)
    try:
        while not stop and rclpy.ok():
            executor.spin_once(timeout_sec=0.05)
    except ExternalShutdownException:
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
