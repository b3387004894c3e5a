"""The ``uvc`` application: command line, mission config, runner, console, journal."""
