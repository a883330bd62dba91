"""``pitfleet serve`` (the dispatch service) and ``pitfleet fms`` (a simulated FMS that drives it).

FastAPI and uvicorn are imported only when these commands run: without the ``serve`` extra they say in one
line how to install it.
"""

from __future__ import annotations

import argparse
import errno
import ipaddress
import os
import signal
from typing import Any

from pitfleet.cli.args import MINE_HELP, TEST_SET_HELP, hours, output_path, positive_float, positive_int, seed, test_set
from pitfleet.console import printable
from pitfleet.errors import PitfleetError
from pitfleet.mine.limits import MAX_TRUCKS

MAX_SHED_AFTER_MS = 10_000
"""the largest ``--shed-after-ms`` (the service's own constant; the CLI must not import the serve extra)"""

DEFAULT_DB = "pitfleet-serve.sqlite"
"""the service's database when ``--db`` is not given (in the current folder)"""
INSTALL_HINT = "pip install 'pitfleet[serve]'"


def _need_serve_extra() -> None:
    try:
        import fastapi  # noqa: F401
        import httpx  # noqa: F401
        import pydantic  # noqa: F401
        import uvicorn  # noqa: F401
    except ImportError as err:
        raise PitfleetError(f"serve: {err.name or 'fastapi'} is not installed; {INSTALL_HINT}") from None


def add_commands(commands: Any) -> None:
    """Add ``serve`` and ``fms`` to the top-level subparsers."""
    serve = commands.add_parser("serve", help="run the real-time dispatch service (needs pitfleet[serve])")
    serve.add_argument("--mine", required=True, help=MINE_HELP)
    serve.add_argument("--test-set", type=test_set, default=None, help=TEST_SET_HELP)
    serve.add_argument("--policy", default="sptf",
                       help="dispatcher name, or a .pt checkpoint trained on a mine of this shape (default sptf)")
    serve.add_argument("--policy-sha256", default=None, help="pin a checkpoint policy to this sha256")
    serve.add_argument("--fallback", default="sptf", help="rule that answers when the policy cannot (default sptf)")
    serve.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    serve.add_argument("--port", type=positive_int("--port", minimum=0, maximum=65535), default=8000,
                       help="port (default 8000; 0 picks a free one)")
    serve.add_argument("--db", default=DEFAULT_DB, help=f"SQLite database of the logs (default {DEFAULT_DB})")
    serve.add_argument("--db-sync", choices=("full", "normal"), default="full",
                       help="full: a commit survives a power cut (default); normal: survives kill -9 only")
    serve.add_argument("--tokens", default=None,
                       help="file of tokens, one name:token:scope,scope a line (also PITFLEET_TOKENS, ';' between)")
    serve.add_argument("--insecure-local", action="store_true",
                       help="accept requests without tokens (only when binding a loopback address)")
    serve.add_argument("--deadline-ms", type=positive_int("--deadline-ms", maximum=10_000), default=200,
                       help="an assignment's deadline when the request gives none, ms (default 200)")
    serve.add_argument("--stale-after-s", type=positive_float("--stale-after-s"), default=120.0,
                       help="the fallback answers when no event came for this long, s (default 120)")
    serve.add_argument("--max-inflight", type=positive_int("--max-inflight", maximum=10_000), default=16,
                       help="requests in progress before new ones are shed with 503 (default 16)")
    serve.add_argument("--shed-after-ms", type=positive_int("--shed-after-ms", minimum=0, maximum=MAX_SHED_AFTER_MS),
                       default=0, help="while the service keeps running more than this late, new requests are shed "
                                       "with 503, ms (default 0: never)")
    serve.set_defaults(handler=cmd_serve)

    fms = commands.add_parser("fms", help="run a simulated shift whose decisions come from a pitfleet service")
    fms.add_argument("--mine", required=True, help=MINE_HELP)
    fms.add_argument("--test-set", type=test_set, default=None, help=TEST_SET_HELP)
    fms.add_argument("--url", required=True, help="the service, e.g. http://127.0.0.1:8000")
    fms.add_argument("--token", default=None, help="bearer token with dispatch and read (default: PITFLEET_TOKEN)")
    fms.add_argument("--hours", type=hours, default=None, help="shift length (default: the mine's, else 8)")
    fms.add_argument("--trucks", type=positive_int("--trucks", maximum=MAX_TRUCKS), default=None,
                     help="rescale the fleet to N trucks")
    fms.add_argument("--seed", type=seed, default=0, help="seed of every random source (default 0)")
    fms.add_argument("--deadline-ms", type=positive_int("--deadline-ms", maximum=10_000), default=None,
                     help="deadline sent with each assignment request, ms")
    fms.add_argument("--own-rule", default="sptf", help="the FMS's own rule in shadow or off mode (default sptf)")
    fms.add_argument("--speed", type=positive_float("--speed"), default=None,
                     help="simulated seconds per wall-clock second, to watch the map (default: as fast as it goes)")
    fms.add_argument("--json", default=None, help="write the KPIs to this JSON file")
    fms.set_defaults(handler=cmd_fms)


def _loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def cmd_serve(args: argparse.Namespace) -> int:
    _need_serve_extra()
    import uvicorn

    from pitfleet._io import ExclusiveLock
    from pitfleet.dispatch import make_dispatcher
    from pitfleet.mine import resolve_mine
    from pitfleet.serve.app import ServiceConfig, create_app
    from pitfleet.serve.auth import load_tokens
    from pitfleet.serve.policy import load_policy

    tokens = load_tokens(args.tokens, os.environ.get("PITFLEET_TOKENS"))
    if args.insecure_local and not _loopback(args.host):
        raise PitfleetError(f"--insecure-local: refused with --host {printable(args.host)}; it is for a loopback "
                            "address (127.0.0.1) only: give --tokens for any other")
    if not len(tokens) and not args.insecure_local:
        raise PitfleetError("--tokens: no tokens are configured; give --tokens FILE or PITFLEET_TOKENS "
                            "(name:token:scope,scope), or --insecure-local on 127.0.0.1")
    make_dispatcher(args.fallback, "--fallback")
    mine = resolve_mine(args.mine, args.test_set)
    policy = load_policy(args.policy, args.policy_sha256, mine)
    db = args.db
    folder = os.path.dirname(os.path.abspath(db))
    if not os.path.isdir(folder):
        raise PitfleetError(f"--db: the folder of {printable(db)} does not exist; create it or give another --db")
    with ExclusiveLock(f"{db}.lock", f"the service database {db}"):
        app = create_app(ServiceConfig(mine=mine, policy=policy, fallback=args.fallback, db=db,
                                       tokens=tokens, insecure_local=args.insecure_local,
                                       deadline_ms=args.deadline_ms, stale_after_s=args.stale_after_s,
                                       max_inflight=args.max_inflight, shed_after_ms=args.shed_after_ms,
                                       db_sync=args.db_sync.upper()))
        sock = _bind(args.host, args.port)
        bound_host, bound_port = sock.getsockname()[:2]
        shown = f"[{bound_host}]" if ":" in bound_host else bound_host
        print(f"pitfleet serve: {printable(mine.name)}, policy {policy.name}, database {printable(db)}, "
              f"http://{printable(shown)}:{bound_port}", flush=True)
        server = uvicorn.Server(uvicorn.Config(app, log_level="warning", access_log=False))
        # uvicorn shuts down gracefully on SIGTERM and then raises the signal again with the handler it found;
        # with this one a stop asked by a supervisor (systemd, Docker) is a clean exit, status 0, not death by
        # the signal (143)
        previous = signal.signal(signal.SIGTERM, _stop_requested)
        try:
            server.run(sockets=[sock])
        except _StopRequested:
            print("pitfleet serve: stopped (SIGTERM); every acknowledged request is in the database", flush=True)
        finally:
            signal.signal(signal.SIGTERM, previous)
    return 0


class _StopRequested(Exception):
    """SIGTERM, raised again by uvicorn after its graceful shutdown."""


def _stop_requested(_signum: int, _frame: Any) -> None:
    raise _StopRequested


def _bind(host: str, port: int) -> Any:
    """A listening socket on ``host:port`` (port 0: a free one), or a one-line error naming the flag.

    Binding here, before the banner, means a busy port or an unknown host is a ``--port``/``--host`` error with
    exit status 2, and the banner shows the port actually bound.
    """
    import socket

    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except (socket.gaierror, UnicodeError) as err:
        raise PitfleetError(f"--host: {printable(host)} does not resolve ({err}); give an address of this machine, "
                            "e.g. 127.0.0.1") from None
    family, kind, proto, _, address = infos[0]
    sock = socket.socket(family, kind, proto)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(address)
        sock.listen(2048)
    except OSError as err:
        sock.close()
        if err.errno in (errno.EADDRINUSE, errno.EACCES):
            why = "is in use" if err.errno == errno.EADDRINUSE else "needs privileges"
            raise PitfleetError(f"--port: {port} on {printable(host)} {why} ({err.strerror}); give another --port "
                                "(0 picks a free one)") from None
        raise PitfleetError(f"--host: cannot bind {printable(host)} ({err.strerror}); give an address of this "
                            "machine, e.g. 127.0.0.1") from None
    sock.setblocking(False)
    return sock


def cmd_fms(args: argparse.Namespace) -> int:
    _need_serve_extra()
    import httpx

    from pitfleet._io import atomic_write_text
    from pitfleet.dispatch import make_dispatcher
    from pitfleet.mine import resolve_mine
    from pitfleet.serve.fms import run_fms
    from pitfleet.sim import SimConfig

    if not args.url.startswith(("http://", "https://")):
        raise PitfleetError(f"--url: {printable(args.url)} is not an http(s) URL; e.g. http://127.0.0.1:8000")
    token = args.token or os.environ.get("PITFLEET_TOKEN")
    make_dispatcher(args.own_rule, "--own-rule")
    json_path = output_path(args.json, ".json", "--json") if args.json else None
    mine = resolve_mine(args.mine, args.test_set)
    if args.trucks is not None:
        mine = mine.with_fleet_size(args.trucks)
    spawn = "depot" if mine.is_graph and mine.depot is not None else "random"
    config = SimConfig(hours=args.hours or mine.shift_hours or 8.0, seed=args.seed, spawn=spawn)
    stats: dict[str, Any] = {}
    with httpx.Client(base_url=args.url, timeout=10.0) as client:
        result = run_fms(mine, client, token, config, own_rule=args.own_rule, deadline_ms=args.deadline_ms,
                         stats=stats, speed=args.speed)
    if json_path:
        atomic_write_text(json_path, result.to_json() + "\n")
    sources = ", ".join(f"{k} {v}" for k, v in sorted(stats["sources"].items()))
    print(f"{printable(mine.name)}: {result.trucks} trucks, {result.hours:g} h, policy {printable(result.policy)}, "
          f"seed {result.seed}: {result.tons_delivered:.0f} t delivered, {result.cycles} cycles; "
          f"{stats['events']} events, {stats['assignments']} assignments ({sources})")
    if json_path:
        print(f"wrote {printable(json_path)}")
    return 0
