"""``python -m mission``: the ``uvc`` command."""

from mission.cli import main

if __name__ == "__main__":  # not when a spawned child process imports it
    raise SystemExit(main())
