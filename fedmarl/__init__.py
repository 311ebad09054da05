"""fedmarl: federated multi-agent RL for UAV swarms, one installed namespace.

The floors, bottom up (each imports only those below it):

* ``fedmarl.sim`` — scenarios as pure numpy functions, PettingZoo wrappers (repository folder ``sim/``);
* ``fedmarl``'s own modules — config, wire codec, bus (Zenoh and in-memory), key layout, fault
  models, aggregation strategies, the run directory (folder ``fedmarl/``);
* ``fedmarl.agents`` — torch learners and the UAV process loop (folder ``agents/``);
* ``fedmarl.coordinator`` — the coordinator, launchers, the debug driver and the offline
  experiments (folder ``coordinator/``);
* ``fedmarl.cli`` — the ``fedmarl`` command (also ``python -m fedmarl``).

Importing ``fedmarl`` itself loads nothing heavy (Zenoh is imported only by ``fedmarl.zenoh_bus``);
the core modules never import torch, ``fedmarl.sim``, ``fedmarl.agents`` or ``fedmarl.coordinator``.
"""

__version__ = "0.1.0"
