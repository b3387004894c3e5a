"""``uvc site check SITE.toml [--credentials FILE]``: validate a site file, its rooms' missions and the credentials.

Every room's mission file is loaded as ``uvc run`` loads it (a bad one is its one-line
error, exit 3), every robot is listed, and the credentials file is read and its
permissions checked (others must have no access to it; exit 3 otherwise). Nothing is
planned and no driver is opened.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mission.site import check_site, load_site


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("site", help="check a site file (rooms, robots, API settings)")
    ssub = p.add_subparsers(dest="site_command", metavar="ACTION", required=True)
    check = ssub.add_parser("check", help="validate SITE.toml, its missions and the credentials file")
    check.add_argument("site", type=Path, help="SITE.toml")
    check.add_argument("--credentials", type=Path, help="the credentials file (default: the site's api.credentials)")
    check.set_defaults(func=site_check)


def site_check(args: argparse.Namespace) -> int:
    site = load_site(args.site)
    for line in check_site(site, args.credentials):
        print(line)
    print("ok")
    return 0
