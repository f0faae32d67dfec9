"""Run the ``formation-control`` command: ``python -m formation_control``."""

from formation_control.cli import main

raise SystemExit(main())
