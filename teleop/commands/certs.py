"""``teleop certs init DIR``: a CA and one certificate per role, for ``--secure DIR``."""

from __future__ import annotations

import argparse
import datetime as dt
import sys
from pathlib import Path

from teleop.transport.acl import ROLES


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``teleop certs`` (and its ``init`` action) to the root parser."""
    from teleop.transport.certs import LOOPBACK_HOSTS, CertSpec

    p = sub.add_parser(
        "certs",
        help="make the certificates of --secure (mutual TLS and access control by role)",
        description="Certificates for running every process with --secure DIR: mutual TLS on "
        "every Zenoh link and access control by role (docs/security.md).",
    )
    actions = p.add_subparsers(dest="action", metavar="{init}", required=True,
                               parser_class=type(p))  # fmt: skip
    init = actions.add_parser(
        "init",
        help="write a CA and one certificate and key per role into DIR",
        description=f"Writes DIR/ca.pem (a new CA) and, for each role ({', '.join(ROLES)}), "
        "DIR/<role>.pem (CN = the role, for TLS client and server, signed by the CA) and "
        "DIR/<role>.key (mode 0600). The CA's key is not kept. Each host of a multi-host run "
        "needs ca.pem and its own role's two files only.",
        epilog="Example: teleop certs init certs --host plant.lab --host 10.0.0.2 && "
        "teleop demo --secure certs",
    )
    init.add_argument("dir", type=Path, metavar="DIR", help="the folder to write (made if missing)")
    init.add_argument("--host", dest="hosts", action="append", default=[], metavar="NAME|IP",
                      help="a further DNS name or IP address the certificates answer to, "
                      f"besides {' and '.join(LOOPBACK_HOSTS)} (repeatable)")  # fmt: skip
    init.add_argument("--days", type=int, default=CertSpec.valid_days, metavar="N",
                      help=f"validity in days (default: {CertSpec.valid_days})")  # fmt: skip
    init.add_argument("--force", action="store_true",
                      help="replace the files of an existing folder")  # fmt: skip
    init.set_defaults(func=run_init)


def run_init(args: argparse.Namespace) -> int:
    """Issue and write the folder; print what was written."""
    from teleop.transport.certs import CertSpec, issue, write_folder

    spec = CertSpec(hosts=tuple(args.hosts), valid_days=args.days)
    paths = write_folder(args.dir, issue(spec, dt.datetime.now(dt.UTC)), force=args.force)
    print(
        f"teleop certs: wrote {len(paths)} files to {args.dir} (CA, and {', '.join(ROLES)}; "
        f"names {', '.join(spec.names)}; valid {spec.valid_days} days)",
        file=sys.stderr,
    )
    for path in paths:
        print(path)
    return 0
