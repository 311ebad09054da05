"""``python -m fedmarl``: the ``fedmarl`` command (fedmarl.cli)."""

from fedmarl.cli import main

raise SystemExit(main())
