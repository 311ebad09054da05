"""fedmarl: the runtime core — config, wire codec, bus (Zenoh and in-memory), key layout,
fault models, aggregation strategies and the run directory.

Import the modules you need (``from fedmarl import wire, keys``); importing ``fedmarl`` itself
loads nothing heavy (Zenoh is imported only by ``fedmarl.zenoh_bus``). This package never
imports torch, ``sim``, ``agents`` or ``coordinator``.
"""

__version__ = "0.1.0"
