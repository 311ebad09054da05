"""The experiment tooling around runs: sweeps over configs and seeds, evaluation of trained
policies, choosing a snapshot, reports, plots and the statistics behind every table.

Each module does one job: ``grid`` (a sweep's cells), ``sweep`` (running them), ``tables`` (a
sweep's results), ``evaluate`` (``fedmarl eval``), ``selection`` (``fedmarl select``), ``report``
(``fedmarl report``), ``plots``, ``stats``. None is needed to train: they drive the runtime
(``fedmarl.coordinator.plan``, ``build``, ``runners``) from outside, as a user would; nothing in
the runtime imports them.
"""
