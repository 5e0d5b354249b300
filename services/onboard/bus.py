"""The one helper for Zenoh: session configuration, CLI flags, key expressions, JSON publishing.

Every service and the ground station build their Zenoh session here so that they all speak
on the same terms:

- ``peer`` mode on loopback by default, **multicast scouting off** (nothing leaves the machine
  unless asked for): a peer listens on ``tcp/127.0.0.1:0`` (a free port) and connects to
  :data:`DEFAULT_ROUTER` (where ``skylight router`` listens), so several local processes meet
  through the router, or through one peer that was given ``--listen`` on a known port.
- ``client`` mode to a router (``--mode client --connect tcp/host:7447``) for real deployments.
- ``router`` mode for ``skylight router``.
- **Authenticated**, the default: every link is TLS with mutual authentication against one
  CA (``skylight certs``), services are clients of a router, and the router enforces the "Who
  may say what" table (docs/architecture.md) as Zenoh access-control rules on the
  certificates' common names, deny by default (:func:`access_control`). A service's
  certificates come from ``--tls-dir DIR``, else from :func:`default_cert_dir`
  (``$SKYLIGHT_CERTS``, else ``~/.config/skylight/certs``); with neither it refuses to start
  (:func:`bus_settings_from_args`). The mission runners make short-lived certificates of their
  own for each run (``services.missions.run_bus``).
- **Open** only with ``--insecure``: no TLS, no access control, and
  :meth:`BusSettings.security_note` says so once, loudly, at start-up.

Usage in a service::

    with zenoh.open(settings.bus.to_config()) as session:
        out = Outbox(session, sender="scheduler-r1")
        out.put(keys.event, Event, kind="info", text="up")
"""

from __future__ import annotations

import argparse
import json
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from schemas.messages import KEY_KINDS, MAX_PAYLOAD_BYTES

#: Where ``skylight router`` listens by default and where peers and clients look for it.
DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
#: A peer's own listener when none is given: loopback, any free port.
DEFAULT_PEER_LISTEN = "tcp/127.0.0.1:0"
#: The simulated-clock key (not per rover: one mission runner drives every process).
CLOCK_KEY = "skylight/clock"
#: The environment variable naming the certificate folder a standalone service uses when no
#: ``--tls-dir`` is given.
CERTS_ENV = "SKYLIGHT_CERTS"

_MODES = ("peer", "client", "router")

#: The largest message Zenoh reassembles on any link, bytes: the largest payload a receiver
#: decodes (``schemas.messages.MAX_PAYLOAD_BYTES``) plus room for the key and the header. A
#: larger message is dropped fragment by fragment as it arrives, never held whole (Zenoh's
#: default is 1 GiB).
DEFAULT_MAX_MESSAGE_BYTES = MAX_PAYLOAD_BYTES + 65_536
#: Bytes a message's key and framing take on the link besides its payload, at most (a bound
#: for :func:`fits_link`, far above what a key and a Zenoh header need).
LINK_OVERHEAD_BYTES = 4_096


def fits_link(payload: bytes | str, max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES) -> bool:
    """Whether a payload passes a link whose receivers drop messages over
    ``max_message_bytes`` (a larger one is put, and dropped on the way: a lockstep sender
    must not count it as sent)."""
    return len(payload) + LINK_OVERHEAD_BYTES <= max_message_bytes


@dataclass(frozen=True)
class TlsFiles:
    """The PEM files of one identity: the CA that signs every peer, its certificate and key.

    ``identity`` is the certificate's common name (``router``, ``ground``, ``mission``, a
    rover id, ``scheduler-<rover>``): what the router's access rules know it by.
    """

    ca: Path
    cert: Path
    key: Path
    identity: str

    def __post_init__(self) -> None:
        for what, p in (("CA certificate", self.ca), ("certificate", self.cert),
                        ("private key", self.key)):
            if not p.is_file():
                raise ValueError(f"TLS {what} {p} is not a file (make development ones with "
                                 "`skylight certs --out DIR`)")

    @classmethod
    def from_dir(cls, folder: Path, identity: str) -> TlsFiles:
        """``ca.pem``, ``<identity>.pem`` and ``<identity>.key`` in ``folder/<identity>/``
        (the layout of ``skylight certs``) when that folder exists, else in ``folder`` (one
        host's own folder, as deployed)."""
        if (folder / identity).is_dir():
            folder = folder / identity
        return cls(ca=folder / "ca.pem", cert=folder / f"{identity}.pem",
                   key=folder / f"{identity}.key", identity=identity)


@dataclass(frozen=True)
class BusSettings:
    """How to join the Zenoh network.

    Attributes
    ----------
    mode : str
        peer (default), client (to a router) or router.
    connect : tuple of str
        Endpoints to connect to (``tcp/127.0.0.1:7447``). Empty: :data:`DEFAULT_ROUTER` for
        clients and for peers without ``listen``; nothing for a router or a peer given
        ``listen`` (it is the meeting point others connect to).
    listen : tuple of str
        Endpoints to listen on. Empty: :data:`DEFAULT_PEER_LISTEN` for a peer,
        :data:`DEFAULT_ROUTER` for a router, nothing for a client.
    multicast_scouting : bool
        Discover peers by UDP multicast (off by default: tests and shared machines must not
        find strangers).
    """

    mode: str = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    multicast_scouting: bool = False
    tls: TlsFiles | None = None
    acl_rovers: tuple[str, ...] = ()
    max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES

    def __post_init__(self) -> None:
        if not 65_536 <= self.max_message_bytes <= 2**30:
            raise ValueError(f"max_message_bytes must be 64 KiB..1 GiB, got "
                             f"{self.max_message_bytes}")
        if self.mode not in _MODES:
            raise ValueError(f"bus mode must be one of {_MODES}, got {self.mode!r}")
        if self.tls is not None:
            if self.mode == "peer":
                raise ValueError("with TLS a service is a client of a router (--mode client), "
                                 "which enforces the access rules; peers would bypass them")
            for ep in (*self.connect, *self.listen):
                if not ep.startswith("tls/"):
                    raise ValueError(f"with TLS every endpoint is tls/host:port, got {ep!r}")
        elif self.acl_rovers:
            raise ValueError("access rules need TLS identities: give --tls-dir")
        for ep in (*self.connect, *self.listen):
            if "/" not in ep:
                raise ValueError(f"Zenoh endpoint {ep!r} must look like tcp/127.0.0.1:7447")
        if self.mode == "client" and self.listen:
            raise ValueError("a Zenoh client does not listen; drop --listen or use --mode peer")

    @property
    def effective_connect(self) -> tuple[str, ...]:
        if self.connect:
            return self.connect
        # a router, or a peer given its own --listen, is the meeting point: it waits
        if self.mode == "router" or (self.mode == "peer" and self.listen):
            return ()
        return (self._default_router,)

    @property
    def effective_listen(self) -> tuple[str, ...]:
        if self.listen:
            return self.listen
        return {"peer": (DEFAULT_PEER_LISTEN,), "router": (self._default_router,),
                "client": ()}[self.mode]

    @property
    def _default_router(self) -> str:
        return DEFAULT_ROUTER.replace("tcp/", "tls/") if self.tls else DEFAULT_ROUTER

    def security_note(self) -> str:
        """One line for the start-up log: who can reach this bus and what they may do."""
        if self.tls is None:
            return ("WARNING: INSECURE: Zenoh is open: no TLS, no access control; any process "
                    "that reaches these endpoints can read and forge every message (asked for "
                    "with --insecure; see docs/operations.md)")
        rules = (f", access rules for rovers {', '.join(self.acl_rovers)}, deny by default"
                 if self.acl_rovers else "")
        return f"Zenoh over mutual TLS as {self.tls.identity!r} (CA {self.tls.ca}){rules}"

    def to_config(self) -> Any:
        """A ``zenoh.Config`` for these settings.

        A client refuses to open (``zenoh.ZError``) when no router answers at its endpoints;
        a peer opens regardless and connects when the other side appears.
        """
        import zenoh

        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("connect/endpoints", json.dumps(list(self.effective_connect)))
        conf.insert_json5("listen/endpoints", json.dumps(list(self.effective_listen)))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        conf.insert_json5("transport/link/rx/max_message_size", json.dumps(self.max_message_bytes))
        # no shared memory: zenoh 1.x copies a put over 3 KB between processes of one host into
        # a shared segment when both ends agree (lazily, so only sometimes), and a message that
        # comes that way escapes max_message_size: an over-limit put then arrived in 3 of 9 runs
        # of the transport test on a loaded host
        conf.insert_json5("transport/shared_memory/enabled", "false")
        if self.tls is not None:
            t = self.tls
            conf.insert_json5("transport/link/tls", json.dumps({
                "root_ca_certificate": str(t.ca), "enable_mtls": True,
                "listen_certificate": str(t.cert), "listen_private_key": str(t.key),
                "connect_certificate": str(t.cert), "connect_private_key": str(t.key),
                "verify_name_on_connect": True, "close_link_on_expiration": True}))
        if self.acl_rovers:
            conf.insert_json5("access_control", json.dumps(access_control(self.acl_rovers)))
        return conf


def zenohd_config(rovers: tuple[str, ...], cert_dir: str = "/certs",
                  listen: str = "tls/0.0.0.0:7447") -> dict:
    """The official Zenoh router's (``zenohd --config``) configuration: router mode, mutual TLS
    with the ``router`` certificate in ``cert_dir``, and :func:`access_control`."""
    return {"mode": "router", "listen": {"endpoints": [listen]},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"shared_memory": {"enabled": False},  # see BusSettings.to_config
                          "link": {"rx": {"max_message_size": DEFAULT_MAX_MESSAGE_BYTES},
                                   "tls": {
                "root_ca_certificate": f"{cert_dir}/ca.pem", "enable_mtls": True,
                "listen_certificate": f"{cert_dir}/router.pem",
                "listen_private_key": f"{cert_dir}/router.key",
                "connect_certificate": f"{cert_dir}/router.pem",
                "connect_private_key": f"{cert_dir}/router.key",
                "verify_name_on_connect": True}}},
            "access_control": access_control(rovers)}


_PUB = ["put"]
_SUB = ["declare_subscriber"]
#: What an identity may be told exists (declarations only, no data): publishers must learn of
#: subscribers and queriers of queryables, or nothing is routed to them.
_DISCOVERY = ["declare_subscriber", "declare_queryable", "liveliness_token",
              "declare_liveliness_subscriber"]


def access_control(rovers: tuple[str, ...], ground: str = "ground",
                   runner: str = "mission", router: str = "router") -> dict:
    """The router's Zenoh ``access_control`` section: the "Who may say what" table of
    docs/architecture.md.

    Deny by default; subjects are certificate common names (mutual TLS). Per rover ``r``:
    the ground may put ``skylight/r/cmd`` and read everything of ``r`` and the clock; rover ``r`` may put
    ``state`` and ``image`` and read its plan, ack, cmd, the clock, ``plan/latest`` and
    ``journaled``; ``scheduler-r`` may put plan, coverage, event, ack, answer ``plan/latest``,
    ``status`` and ``journaled``,
    hold the liveliness token and read its rover's state and images, cmd and the clock; the
    mission runner may put the clock. Lockstep: rover ``r`` may put ``skylight/r/done/rover``
    and ``scheduler-r`` ``skylight/r/done/scheduler`` (each its own "done up to t"), which
    the mission runner reads (and the ground, which reads everything of its rovers). Other routers (``router``) are trusted in full.

    A team (several ``rovers``): ``scheduler-r`` may also put ``skylight/r/team`` and answer
    ``skylight/r/team/latest`` (its own id only), and read its team-mates' ``team``, query
    their ``team/latest`` and watch their liveliness tokens; nothing else of theirs (not their
    plans to their rovers, not their acks), and no rover reads another's keys. The team news
    must still come from ``scheduler-<q>`` on ``skylight/<q>/team`` (receivers check the
    payload's sender against the key, as for every message).
    Ingress rules say what an identity may send, egress rules what it may receive.
    """
    rules: list[dict] = []
    subjects: list[dict] = []
    policies: list[dict] = []

    def grant(who: str, rid: str, messages: list[str], flow: str, keys: list[str]) -> None:
        rules.append({"id": rid, "messages": messages, "flows": [flow], "permission": "allow",
                      "key_exprs": keys})
        policies.append({"rules": [rid], "subjects": [who]})

    def subject(name: str) -> None:
        subjects.append({"id": name, "cert_common_names": [name]})

    for name in (ground, runner, router):
        subject(name)
    grant(router, "router-all", ["put", "delete", "query", "reply", *_DISCOVERY,
                                 "liveliness_query"], "ingress", ["**"])
    grant(router, "router-all-out", ["put", "delete", "query", "reply", *_DISCOVERY,
                                     "liveliness_query"], "egress", ["**"])
    grant(runner, "runner-clock", _PUB, "ingress", [CLOCK_KEY])
    # the ground station shows mission time: it may follow the clock
    grant(ground, "ground-clock", [*_SUB, "declare_liveliness_subscriber"], "ingress", [CLOCK_KEY])
    grant(ground, "ground-clock-data", ["put", *_DISCOVERY], "egress", [CLOCK_KEY])
    grant(runner, "runner-discovery", _DISCOVERY, "egress", [CLOCK_KEY])
    if rovers:  # lockstep: the runner hears every participant's "done up to t", nothing else
        dones = [x for r in rovers for x in (RoverKeys(r).rover_done, RoverKeys(r).scheduler_done)]
        grant(runner, "runner-done", _SUB, "ingress", dones)
        grant(runner, "runner-done-data", ["put", *_DISCOVERY], "egress", dones)
    for r in rovers:
        k = RoverKeys(r)
        sched = f"scheduler-{r}"
        subject(r)
        subject(sched)
        mine = [f"skylight/{r}/**"]
        grant(ground, f"ground-{r}-cmd", _PUB, "ingress", [k.cmd])
        grant(ground, f"ground-{r}-read", [*_SUB, "query", "liveliness_query",
                                           "declare_liveliness_subscriber"], "ingress", mine)
        grant(ground, f"ground-{r}-data", ["put", "reply", *_DISCOVERY], "egress", mine)
        grant(r, f"{r}-put", _PUB, "ingress", [k.state, k.image, k.rover_done])
        grant(r, f"{r}-read", [*_SUB, "query"], "ingress",
              [k.plan, k.ack, k.cmd, CLOCK_KEY, k.plan_latest, k.journaled])
        grant(r, f"{r}-data", ["put"], "egress", [k.plan, k.ack, k.cmd, CLOCK_KEY])
        grant(r, f"{r}-replies", ["reply"], "egress", [k.plan_latest, k.journaled])
        grant(r, f"{r}-discovery", _DISCOVERY, "egress", [*mine, CLOCK_KEY])
        grant(sched, f"{sched}-put", _PUB, "ingress",
              [k.plan, k.coverage, k.event, k.ack, k.scheduler_done])
        grant(sched, f"{sched}-serve", ["declare_queryable", "reply"], "ingress",
              [k.plan_latest, k.status, k.journaled])
        grant(sched, f"{sched}-alive", ["liveliness_token", "liveliness_query"], "ingress",
              [k.liveliness])
        grant(sched, f"{sched}-read", _SUB, "ingress", [k.state, k.image, k.cmd, CLOCK_KEY])
        grant(sched, f"{sched}-data", ["put"], "egress", [k.state, k.image, k.cmd, CLOCK_KEY])
        grant(sched, f"{sched}-queries", ["query"], "egress",
              [k.plan_latest, k.status, k.journaled])
        # its own health check (compose.yaml) asks its status under its own identity
        grant(sched, f"{sched}-health", ["query"], "ingress", [k.status])
        grant(sched, f"{sched}-health-reply", ["reply"], "egress", [k.status])
        grant(sched, f"{sched}-discovery", _DISCOVERY, "egress", [*mine, CLOCK_KEY])
        mates = [RoverKeys(q) for q in rovers if q != r]
        grant(sched, f"{sched}-team-put", _PUB, "ingress", [k.team])
        grant(sched, f"{sched}-team-serve", ["declare_queryable", "reply"], "ingress",
              [k.team_latest])
        grant(sched, f"{sched}-team-queries", ["query"], "egress", [k.team_latest])
        if mates:
            grant(sched, f"{sched}-team-read", [*_SUB, "query", "liveliness_query",
                                                "declare_liveliness_subscriber"], "ingress",
                  [x for q in mates for x in (q.team, q.team_latest, q.liveliness)])
            grant(sched, f"{sched}-team-data", ["put", "reply", *_DISCOVERY], "egress",
                  [x for q in mates for x in (q.team, q.team_latest, q.liveliness)])
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def add_bus_arguments(parser: argparse.ArgumentParser, *, with_mode: bool = True) -> None:
    """Add the shared Zenoh flags (``--mode``, ``--connect``, ``--listen``, ``--multicast``,
    the TLS flags).

    ``with_mode=False`` leaves out ``--mode`` (for ``skylight router``, always a router).
    """
    g = parser.add_argument_group("Zenoh")
    if with_mode:
        g.add_argument("--mode", choices=_MODES, default=None,
                       help="Zenoh mode (default: client of a router over TLS; peer on "
                            "loopback with --insecure)")
    g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to connect to, repeatable (default: tls/127.0.0.1:7447; "
                        f"{DEFAULT_ROUTER} with --insecure)")
    g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help=f"endpoint to listen on, repeatable (peer default: {DEFAULT_PEER_LISTEN})")
    g.add_argument("--multicast", action="store_true",
                   help="enable UDP multicast scouting (off by default)")
    t = parser.add_argument_group(
        "Zenoh security", "mutual TLS against one CA; the router enforces who may say what "
        "(see `skylight certs` and docs/operations.md)")
    t.add_argument("--tls-dir", type=Path, metavar="DIR",
                   help="folder of ca.pem, <identity>.pem and <identity>.key "
                        "(`skylight certs --out DIR` makes development ones)")
    t.add_argument("--tls-identity", metavar="NAME",
                   help="the certificate to use, by common name (default: this service's own "
                        "identity)")
    t.add_argument("--tls-ca", type=Path, metavar="PEM", help="CA certificate (overrides DIR)")
    t.add_argument("--tls-cert", type=Path, metavar="PEM", help="certificate (overrides DIR)")
    t.add_argument("--tls-key", type=Path, metavar="PEM", help="private key (overrides DIR)")
    t.add_argument("--insecure", action="store_true",
                   help="an open bus: no TLS, no access control, anyone who reaches the "
                        "endpoints can read and forge every message (without it, and without "
                        f"--tls-dir, the certificates are taken from ${CERTS_ENV} or "
                        "~/.config/skylight/certs)")


def default_cert_dir() -> Path:
    """Where a standalone service looks for its certificates when no ``--tls-dir`` is given:
    ``$SKYLIGHT_CERTS`` if set, else ``~/.config/skylight/certs`` (a ``skylight certs --out``
    folder, or one identity's own folder as deployed)."""
    env = os.environ.get(CERTS_ENV)
    return Path(env).expanduser() if env else Path.home() / ".config" / "skylight" / "certs"


def tls_from_args(args: argparse.Namespace, identity: str) -> TlsFiles | None:
    """The :class:`TlsFiles` of parsed TLS flags; ``identity`` is the service's own, used
    unless ``--tls-identity`` names another.

    None only with ``--insecure``. Without any TLS flag the certificates come from
    :func:`default_cert_dir`; a ``UserError`` names the folder looked at when they are not
    there (a service never falls back to an open bus by itself).
    """
    from services.pipeline.errors import UserError

    folder = getattr(args, "tls_dir", None)
    files = [getattr(args, f"tls_{k}", None) for k in ("ca", "cert", "key")]
    ident = getattr(args, "tls_identity", None) or identity
    if getattr(args, "insecure", False):
        if folder is not None or any(files) or getattr(args, "tls_identity", None):
            raise UserError("--insecure means no TLS: drop it, or drop the --tls-* flags")
        return None
    if folder is None and not any(files):
        folder = default_cert_dir()
        try:
            return TlsFiles.from_dir(folder, ident)
        except ValueError:
            raise UserError(
                f"no certificates for {ident!r} in {folder} (looked for ca.pem, {ident}.pem "
                f"and {ident}.key there and in {folder / ident}); make them with `skylight "
                f"certs --out {folder}`, give --tls-dir DIR (or set ${CERTS_ENV}), or run on "
                "an open bus with --insecure") from None
    if folder is None and not all(files):
        raise ValueError("give --tls-dir, or all of --tls-ca, --tls-cert and --tls-key")
    base = TlsFiles.from_dir(folder, ident) if folder is not None else None
    ca, cert, key = (f if f is not None else getattr(base, n)
                     for f, n in zip(files, ("ca", "cert", "key"), strict=True))
    return TlsFiles(ca=ca, cert=cert, key=key, identity=ident)


def bus_settings_from_args(args: argparse.Namespace, *, mode: str | None = None,
                           identity: str = "ground",
                           acl_rovers: tuple[str, ...] = ()) -> BusSettings:
    """The :class:`BusSettings` of parsed :func:`add_bus_arguments` flags.

    ``identity`` is the TLS identity of the calling service (its sender id); with TLS (the
    default: :func:`tls_from_args`) and no ``--mode``, the mode is ``client``.
    """
    tls = tls_from_args(args, identity)
    chosen: str = mode or getattr(args, "mode", None) or ("client" if tls else "peer")
    return BusSettings(mode=chosen, connect=tuple(args.connect),
                       listen=tuple(args.listen), multicast_scouting=args.multicast,
                       tls=tls, acl_rovers=acl_rovers)


def parse_key(key: str) -> tuple[str, str] | None:
    """``(rover, kind)`` of a key of this bus: a per-rover key's rover id and its payload kind
    (``schemas.messages.KEY_KINDS``: ``skylight/r1/plan/latest`` is ``("r1", "plan")``), or
    ``("", "clock")`` for the clock key; None for any other key."""
    if key == CLOCK_KEY:
        return "", "clock"
    head, _, rest = key.partition("/")
    rover, _, suffix = rest.partition("/")
    if head != "skylight" or not rover or suffix not in KEY_KINDS:
        return None
    return rover, KEY_KINDS[suffix]


@dataclass(frozen=True)
class RoverKeys:
    """The key expressions of one rover (the key table of docs/architecture.md, ``ack``,
    ``team`` and ``team/latest`` included)."""

    rover: str

    def __post_init__(self) -> None:
        if not self.rover or any(c in self.rover for c in "/*$?#"):
            raise ValueError(f"rover id {self.rover!r} must be non-empty and free of / * $ ? #")

    def _k(self, suffix: str) -> str:
        return f"skylight/{self.rover}/{suffix}"

    @property
    def state(self) -> str:
        return self._k("state")

    @property
    def image(self) -> str:
        return self._k("image")

    @property
    def cmd(self) -> str:
        return self._k("cmd")

    @property
    def plan(self) -> str:
        return self._k("plan")

    @property
    def plan_latest(self) -> str:
        return self._k("plan/latest")

    @property
    def coverage(self) -> str:
        return self._k("coverage")

    @property
    def event(self) -> str:
        return self._k("event")

    @property
    def ack(self) -> str:
        return self._k("ack")

    @property
    def status(self) -> str:
        return self._k("status")

    @property
    def journaled(self) -> str:
        """Queryable of the scheduler: which of the asked seqs its journal holds
        (``JournalCheck``); the rover asks before it takes an ack as final."""
        return self._k("journaled")

    @property
    def team(self) -> str:
        """Team news (``TeamNews``): this rover's scheduler to its team-mates."""
        return self._k("team")

    @property
    def team_latest(self) -> str:
        """Queryable: this rover's team news from its first view (a catch-up)."""
        return self._k("team/latest")

    @property
    def liveliness(self) -> str:
        """The scheduler's liveliness token, on the status key as docs/architecture.md's key
        table has it (liveliness tokens live apart from queryables, so the two do not collide)."""
        return self._k("status")

    @property
    def clock(self) -> str:
        return CLOCK_KEY

    @property
    def rover_done(self) -> str:
        """Lockstep: the rover simulator's ``StepDone`` to the mission runner."""
        return self._k("done/rover")

    @property
    def scheduler_done(self) -> str:
        """Lockstep: the scheduler's ``StepDone`` to the mission runner."""
        return self._k("done/scheduler")


class SeqCounter:
    """Strictly increasing sequence numbers that stay increasing across process restarts.

    Each number is the larger of the previous one plus one and the wall clock in microseconds
    (unless ``start`` is given, the first is the wall clock), so a restarted sender does not
    reuse a seq its receivers have already seen (they would drop its messages as duplicates).
    Thread-safe.
    """

    def __init__(self, start: int | None = None) -> None:
        self._next = int(time.time() * 1e6) if start is None else int(start)
        self._lock = threading.Lock()

    def __call__(self) -> int:
        with self._lock:
            # never below the wall clock: a restarted sender starts above everything this one
            # issued unless it issued more than one number per microsecond on average
            n = max(self._next, int(time.time() * 1e6))
            self._next = n + 1
            return n

    def peek(self) -> int:
        with self._lock:
            return self._next


class Outbox:
    """Publishes messages from one sender: fills ``sender`` and ``seq``, encodes JSON.

    Parameters
    ----------
    session : zenoh.Session
        The open session.
    sender : str
        Sender id put in every header.
    seq : SeqCounter, optional
        Shared counter (default: a new wall-clock-started one).
    on_publish : callable, optional
        Told the key of every message published (a lockstep participant counts them).
    """

    def __init__(self, session: Any, sender: str, seq: SeqCounter | None = None,
                 on_publish: Any = None) -> None:
        self.session, self.sender = session, sender
        self.seq = seq or SeqCounter()
        self.on_publish = on_publish
        self._publishers: dict[str, Any] = {}
        self._lock = threading.Lock()

    def make(self, model: type, **fields: Any) -> Any:
        """A message of ``model`` with this sender's header."""
        return model(sender=self.sender, seq=self.seq(), **fields)

    def put(self, key: str, model: type, **fields: Any) -> Any:
        """Make a message and publish it on ``key``; returns the message."""
        msg = self.make(model, **fields)
        self.publish(key, msg)
        return msg

    def publish(self, key: str, msg: Any) -> None:
        """Publish an already made message (pydantic model) on ``key``."""
        publish_json(self._publisher(key), msg.model_dump_json())
        if self.on_publish is not None:
            self.on_publish(key)

    def _publisher(self, key: str) -> Any:
        import zenoh

        with self._lock:
            pub = self._publishers.get(key)
            if pub is None:
                # BLOCK, not the default DROP: a report must not vanish in a full TX queue
                pub = self.session.declare_publisher(
                    key, encoding=zenoh.Encoding.APPLICATION_JSON,
                    congestion_control=zenoh.CongestionControl.BLOCK)
                self._publishers[key] = pub
            return pub


def in_order(callback: Callable[[Any], None]) -> Any:
    """``callback`` as a Zenoh handler run on the thread that receives the data, so the
    callbacks of several subscriptions see their samples in the order they arrived.

    A plain Python callable is run on a thread of its own per subscription (Zenoh's default,
    ``indirect=True``), and then two keys' samples reach their callbacks in any order: the
    ground station, which subscribes to the clock and to each rover's keys separately, heard a
    lockstep rover's reports up to 57 steps before the clock of their step, and raised false
    "stamps ahead of the mission clock" and "nothing heard" alerts. ``callback`` must be quick
    and never block (put on a queue without waiting), since the link waits for it."""
    import zenoh

    return zenoh.handlers.Callback(callback, indirect=False)


def publish_json(target: Any, payload: str | bytes, key: str | None = None) -> None:
    """Put a JSON payload through a ``zenoh.Publisher`` or, with ``key``, a ``zenoh.Session``."""
    import zenoh

    if key is None:
        target.put(payload)
    else:
        target.put(key, payload, encoding=zenoh.Encoding.APPLICATION_JSON,
                   congestion_control=zenoh.CongestionControl.BLOCK)


def query_json(session: Any, key: str, timeout_s: float = 2.0) -> list[bytes]:
    """Payloads of every successful reply to a ``get`` on ``key`` (a queryable's answer)."""
    out = []
    for reply in session.get(key, timeout=timeout_s):
        ok = reply.ok
        if ok is not None:
            out.append(ok.payload.to_bytes())
    return out


def query_all(session: Any, key: str, payload: bytes | None = None,
              timeout_s: float = 2.0) -> list[bytes]:
    """Payloads of every successful reply to a ``get`` on ``key`` (with ``payload``), each
    replier's own: no consolidation, so a second answerer (an impostor on an open bus) is seen
    beside the real one rather than merged with it."""
    import zenoh

    out = []
    for reply in session.get(key, payload=payload, timeout=timeout_s,
                             consolidation=zenoh.ConsolidationMode.NONE):
        ok = reply.ok
        if ok is not None:
            out.append(ok.payload.to_bytes())
    return out


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """A ``tcp/host:port`` endpoint on a port that was free a moment ago (for tests)."""
    import socket

    with socket.socket() as s:
        s.bind((host, 0))
        return f"tcp/{host}:{s.getsockname()[1]}"
