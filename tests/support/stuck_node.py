"""A node whose teardown hangs as Fast DDS's rcl_node_fini did on CI: run by node_main, it
prints "up" while spinning, "finished" from its last work (``finish``), then its
``destroy_node`` blocks in libc's sleep with the Python lock held (again after a signal
cuts a sleep short), which only node_main's bound on the middleware's teardown
(MIDDLEWARE_TEARDOWN) ends. ``python stuck_node.py``."""

from __future__ import annotations

import ctypes
import sys

from rclpy.node import Node
from tlearn_ros import node_main


class Stuck(Node):
    def __init__(self):
        super().__init__("stuck")
        self.create_timer(0.05, lambda: print("up", flush=True))

    def finish(self):
        print("finished", flush=True)

    def destroy_node(self):
        self.stuck_in_the_middleware()

    def stuck_in_the_middleware(self):
        libc = ctypes.PyDLL(None)
        while True:  # a signal ends libc's sleep early: launch forwards a Ctrl-C a second time
            libc.sleep(60)  # the Python lock held


if __name__ == "__main__":
    sys.exit(node_main.run(Stuck, ["stuck"]))
