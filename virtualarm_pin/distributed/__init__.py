"""Distributed subsystems: each virtual arm in its own process, over datagrams or ZeroMQ.

A node (``virtualarm node SCENARIO --arm NAME --connect ENDPOINT``) builds the shared model from
the scenario itself, with its own Pinocchio data, and answers the plant's joint state of every
step with its tau^i and delta^i (eqs. (9), (10)).

- :mod:`.protocol`: the messages on the wire.
- :mod:`.transport`: how they travel (Unix datagrams on one machine, ZeroMQ over TCP).
- :mod:`.node`: a subsystem serving the plant.
- :mod:`.plant`: the plant's side of each step (asking, summing, dropping faulty nodes).
- :mod:`.processes`: starting and stopping node processes, and a whole distributed run.

The faults of a run are analysed in :func:`virtualarm_pin.tools.analysis.faults`.
"""

from virtualarm_pin.distributed.node import run_node
from virtualarm_pin.distributed.plant import NodesLost, Plant
from virtualarm_pin.distributed.processes import run_distributed, spawn_nodes, stop_processes

__all__ = ["NodesLost", "Plant", "run_distributed", "run_node", "spawn_nodes", "stop_processes"]
