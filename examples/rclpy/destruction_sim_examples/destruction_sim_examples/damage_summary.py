"""Subscribe to the fracture events and print a per-object damage summary.

    ros2 run destruction_sim_examples damage_summary

Next to a running graph (`dsim run`, or the nodes started by hand) or `dsim play BAG`.
Prints one line per event message and, after each, the running totals of the object(s)
it touched; Ctrl-C prints the final totals of every object:

    FRACTURES frame=2 count=3 energy_J=0.4210
    BREAKS frame=2 count=57
    TOTAL object=wall fractured=3 energy_J=0.4210 springs_broken=57
"""
import sys
from collections import defaultdict

import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from destruction_sim_msgs.msg import ElementFractures, ElementGeometry, SpringBreaks

# Events are published reliable keep_all: subscribe the same way, or events can be dropped.
EVENTS = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
# The geometry is latched (transient_local): a late subscriber still gets it.
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


class DamageSummary(Node):
    def __init__(self):
        super().__init__("damage_summary")
        self.names = None            # object names, index = object id
        self.element_object = None   # object id of each element
        self.waiting = []            # events that came before the geometry
        self.fractured = defaultdict(int)
        self.energy = defaultdict(float)
        self.broken = defaultdict(int)
        self.create_subscription(ElementGeometry, "/edem/element_geometry", self.on_geometry, LATCHED)
        self.create_subscription(ElementFractures, "/edem/element_fractures", self.on_fractures, EVENTS)
        self.create_subscription(SpringBreaks, "/edem/spring_breaks", self.on_breaks, EVENTS)
        # events are volatile: a publisher that starts before discovery has matched us loses them
        # for us, so say when we listen (scripts wait for this line)
        print("LISTENING /edem/element_fractures /edem/spring_breaks", flush=True)

    def on_geometry(self, msg):
        # re-sent after a spawn (a new object): the ids of the earlier objects stay the same
        self.names = list(msg.object_names)
        self.element_object = np.asarray(msg.object_ids, dtype=np.int64)
        print(f"GEOMETRY objects={','.join(self.names)} elements={msg.element_count}", flush=True)
        waiting, self.waiting = self.waiting, []
        for handle, m in waiting:
            handle(m)

    def on_fractures(self, msg):
        if self.names is None:
            self.waiting.append((self.on_fractures, msg))
            return
        energies = np.asarray(msg.fracture_energies, dtype=np.float64)
        objects = np.asarray(msg.object_ids, dtype=np.int64)
        print(f"FRACTURES frame={msg.frame} count={msg.count} energy_J={energies.sum():.4f}")
        for o in np.unique(objects):
            self.fractured[int(o)] += int((objects == o).sum())
            self.energy[int(o)] += float(energies[objects == o].sum())
        self.print_totals(np.unique(objects))

    def on_breaks(self, msg):
        if self.names is None:
            self.waiting.append((self.on_breaks, msg))
            return
        # a spring belongs to the object of its first element (springs never join two objects)
        objects = self.element_object[np.asarray(msg.elements_a, dtype=np.int64)]
        print(f"BREAKS frame={msg.frame} count={msg.count}")
        for o in np.unique(objects):
            self.broken[int(o)] += int((objects == o).sum())
        self.print_totals(np.unique(objects))

    def print_totals(self, objects=None):
        ids = sorted(set(self.fractured) | set(self.broken)) if objects is None else [int(o) for o in objects]
        for o in ids:
            name = self.names[o] if self.names and o < len(self.names) else str(o)
            print(f"TOTAL object={name} fractured={self.fractured[o]} energy_J={self.energy[o]:.4f} "
                  f"springs_broken={self.broken[o]}")
        sys.stdout.flush()


def main(args=None):
    rclpy.init(args=args)
    node = DamageSummary()
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        # Not rclpy.spin(): on a signal rclpy shuts the context down from its own thread, and that
        # does not always wake a wait without a timeout. A shell's background job ignores SIGINT, so
        # no KeyboardInterrupt comes either: `kill -INT` hung spin() in 3 of 12 runs under load.
        while executor.context.ok():
            executor.spin_once(timeout_sec=0.2)
    except (KeyboardInterrupt, ExternalShutdownException):   # Ctrl-C, SIGTERM
        pass
    print("FINAL")
    node.print_totals()
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == "__main__":
    main()
