"""``python -m mission``: the ``uvc`` command."""

from mission.cli import main

raise SystemExit(main())
