"""`voltswarm router`: a Zenoh router for a swarm whose peers cannot all reach each other.

Components normally connect to each other directly (gossip through the coordinator tells each where the
others listen). Where a site's hosts cannot all reach each other (different subnets, a firewall between
them), start a router on a host that every side can reach and let every component and the coordinator
`--connect` to it: it forwards between peers that have no direct link, and peers that can reach each
other still talk directly. It listens on 127.0.0.1:7448 unless told otherwise (`--listen` an address the
other hosts reach) and runs until Ctrl-C or SIGTERM. With --secure (TLS endpoints only) it needs the run
id and a certificate named `router` (`voltswarm certs DIR --agents ... --router`): it applies the run's
access control to the peers connected to it, and they accept from it what it forwards.
"""

from __future__ import annotations

import argparse
import sys
import time

from voltswarm.components import shell
from voltswarm.errors import InputError
from voltswarm.runtime import wire
from voltswarm.runtime.security import ROUTER, secure_arguments

LISTEN = "127.0.0.1:7448"


def build_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help=f"where peers connect (default tcp/{LISTEN}, or tls/ with --secure; repeatable: one per "
                   "network the router joins)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="another router or peer to connect to (repeatable)")
    p.add_argument("--run-id", default=None, help="with --secure: the run whose access control it applies")
    secure_arguments(p, "with --secure: ca.pem, every component's <name>.pem and router.pem with router.key")


def main(args: argparse.Namespace) -> int:
    from voltswarm.runtime.bus import BusConfig, opened

    identity = shell.secure_identity(args.secure, args.certs, ROUTER, required=True)
    if identity is not None and args.run_id is None:
        raise InputError("--run-id", "a secure router applies the access control of one run: give its run id")
    if args.run_id is not None and not wire.NAME.match(args.run_id):
        raise InputError("--run-id", f"{args.run_id!r}: use 1–64 letters, digits, '_', '.' or '-'")
    listen = tuple(args.listen) or (f"{'tls' if identity else 'tcp'}/{LISTEN}",)
    shell.check_endpoints(identity is not None, listen=listen, connect=args.connect)
    config = BusConfig(listen=listen, connect=tuple(args.connect), identity=identity, run_id=args.run_id or "",
                       mode="router")
    with opened(config):
        print(f"router: listening on {', '.join(listen)}{' (secure, run ' + args.run_id + ')' if identity else ''}; "
              "Ctrl-C stops it", file=sys.stderr, flush=True)
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            return 0
