"""``co3mandr certs make``: the certificates of a secured rig."""

from __future__ import annotations

import argparse
from pathlib import Path

from co3mandr.cli.common import CliError, SubParsers, command, load, out_option, rig_option


def register(sub: SubParsers) -> None:
    """Add ``certs make``."""
    certs = sub.add_parser("certs", help="certificates for a secured rig (make)",
                           description="Certificates for zenoh's TLS transport.")
    actions = certs.add_subparsers(dest="certs", required=True, metavar="ACTION")
    make = command(
        actions, "make", _make, "certs make",
        help="a CA and a certificate and key per role of the rig",
        description="Make ca.pem (and ca.key) and <role>.pem, <role>.key for coordinator, "
                    "sim, operator, observer, router, module-<id> per module and "
                    "computer-<name> per module computer; the common name is the role. "
                    "Refuses to overwrite.")
    rig_option(make)
    out_option(make)
    make.add_argument("--host", action="append", default=[], metavar="NAME_OR_IP",
                      help="a host name or address the certificates are also valid for "
                           "(besides localhost and 127.0.0.1); repeatable")


def _make(args: argparse.Namespace) -> int:
    from co3mandr.bringup.certs import make_certs
    from runtime.security import roles

    rig = load(args)
    try:
        written = make_certs(rig, Path(args.out), args.host)
    except FileExistsError as exc:
        raise CliError(str(exc)) from None
    except OSError as exc:
        raise CliError(f"--out {args.out}: {exc.strerror or exc}") from None
    print(f"{len(written)} files in {args.out}: ca.pem, ca.key and a certificate and key for "
          + ", ".join(roles(rig)))
    return 0
