"""Exit codes of the ``uvc`` command (documented in the README; keep them in step)."""

from __future__ import annotations

from enum import IntEnum


class ExitCode(IntEnum):
    OK = 0  #: success; a mission ran to completion
    INTERNAL = 1  #: a bug: an unexpected exception (one line on stderr, details in the log)
    USAGE = 2  #: bad command line (argparse)
    INPUT = 3  #: bad input file, field or value (map, room, zone, mission config)
    PLANNING = 4  #: planning failed (infeasible LP, nothing visible, nothing reachable)
    DRIVER = 5  #: a driver could not be opened or failed
    PARTIAL = 10  #: a mission ended with stops skipped or dose short of the plan
    ABORTED = 11  #: a mission aborted: for safety (hazard held too long, lamp fault), by the operator, preflight
    REFUSED = 12  #: a mission refused to start: unclean previous run, outside its time window, no confirmation possible
    SCENARIO = 13  #: ``uvc run --strict``: a scripted scenario event never took effect (the run tested nothing)
    BUSY = 75  #: another run holds the run directory's or the robot's lock (EX_TEMPFAIL: try later)
    INTERRUPTED = 130  #: stopped by SIGINT / SIGTERM at any stage (lamp off, motors stopped)
