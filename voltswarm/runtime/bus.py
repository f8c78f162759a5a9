"""The one bridge to Zenoh: the only module of the project that imports zenoh.

Sessions are peers (no broker): they listen on 127.0.0.1 only unless told otherwise (a port of 0 lets
the OS pick), multicast scouting is off, and they find each other by gossip from the endpoints given to
`connect` (in a local swarm, the coordinator's). The gossip autoconnect strategy
`{"peer": {"to_router": "always", "to_peer": "greater-zid"}}` makes the mesh complete (the default can leave
pairs of a large mesh that never exchange data: docs/concepts/swarm.md, The bus). The transport lease is 1 s in real time,
so a hung peer is seen gone within about that, and 30 s in lockstep, whose steps wait for every peer anyway: there a
peer starved of CPU or paused keeps its transports and loses no message (`voltswarm.runtime.timeouts`).

Received samples never wait in Zenoh's threads. A component's loop reads a `Mailbox`: one subscription
on a key prefix with a FIFO channel, so that a sample goes from Zenoh's receiving thread to the loop's
blocking `recv` (which releases the GIL while it waits) with no Python thread in between: one hand-over
per message, the cheapest path from Zenoh to Python. A reader that wants only the newest message (an agent's
measurements in real time) uses a ring instead: an unread sample keeps its receive buffer resident, so a ring
bounds what a reader that falls behind holds, and it receives as fast as the FIFO (docs/notes/implementation.md, The bus).
Once a backlog is read, glibc keeps its pages until the process's trimming thread gives them back
(`voltswarm.runtime.heap`, started with the first bus). `Mailbox.wake` puts a session-local signal into it
(to stop the loop from another thread): its key suffix starts with `LOCAL` and it carries the mailbox's random
token as attachment, which never leaves the session, so a peer's put on such a key reads as `FORGED` and acts on
nothing. The coordinator, which
must also wait with a timeout, uses an `Inbox` (a callback puts (tag, payload) into a queue). Every
session is closed when its `Bus` closes (use it as a context manager): a Zenoh subscriber's thread would
otherwise keep the process from exiting, and a loop blocked in `recv` returns with `BusClosed`.

Zenoh's threads: two receiving threads per process, which also run the acceptor's and the network's tasks
(`ZENOH_RUNTIME`, unless the environment sets it). With Zenoh's default runtimes (separate acceptor and network
threads as well) every message wakes two or three threads, and a thread's wake-up is the dearest part of a
message on a small virtual machine; with a single receiving thread, closing the transport to a peer whose lease
expired (a hung process) holds every other peer's messages for 20-40 ms (docs/notes/implementation.md, The bus).

Per topic, how a publisher sends (`Topic`):
- LOCKSTEP (meas, set points, states, links, control): congestion control BLOCK, reliable, express. In
  lockstep every message is awaited by someone, so one dropped message would stop the swarm; BLOCK
  turns overload into back-pressure instead of loss, express sends at once instead of batching.
- REALTIME (meas, set points, states in real time): congestion control DROP, reliable, express. Nobody
  waits for a message: one that comes too late is worth nothing, and a peer that stops reading (a hung
  agent) must not stall its senders; the receivers count what they miss.
- TELEMETRY (to the recorder): BLOCK and reliable (every trace row must arrive), and express too: a
  non-express batch waits in its sender's queue, and one queued when its process is SIGSTOPped is lost with
  the transport when the lease expires (docs/concepts/swarm.md, The bus); the rows are already batched, 10 to a
  message, so express costs one send per batch. Its publishers are zenoh-ext's advanced ones
  (`RecordedPublisher`): each keeps its last TELEMETRY_CACHE messages and numbers them, and the recorder's
  subscriptions (`subscribe(..., recover=True)`) ask for those they missed, seen from a gap in the numbers or
  from the publisher's heartbeat: rows lost with a transport that closed (a paused launcher, in real time) come
  back in order instead of being written empty.
"""

from __future__ import annotations

import json
import os
import queue
import secrets
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from enum import Enum
from typing import Any

import zenoh
import zenoh.ext

from voltswarm.runtime import heap
from voltswarm.runtime.security import Identity, access_control, tls_config
from voltswarm.runtime.timeouts import BLOCK_CLOSE_US, LEASE_MS, LOCKSTEP_BLOCK_CLOSE_US, LOCKSTEP_LEASE_MS

Inbox = queue.SimpleQueue[tuple[Any, bytes]]  # (tag, payload bytes)

AUTOCONNECT = {"peer": {"to_router": "always", "to_peer": "greater-zid"}}
FIFO_CAPACITY = 1 << 16  # messages a mailbox keeps unread
RUNTIME = "(rx: (worker_threads: 2), acc: (handover: rx), net: (handover: rx))"  # see the module docstring
LOCAL = "~"  # the key suffixes of session-local signals (`Mailbox.wake`) start with it
FORGED = "~forged"  # what a mailbox reads for a put on a session-local suffix that did not come from `wake`
TELEMETRY_CACHE = 1024  # messages a TELEMETRY publisher keeps for recovery: 10 trace rows each, 102 s at a row per 10 ms
HEARTBEAT_S = 0.25  # a TELEMETRY publisher that sent since its last heartbeat says its last number this often


class Topic(Enum):
    """(congestion control, reliability, express, name): the name keeps TELEMETRY from being LOCKSTEP's alias."""

    LOCKSTEP = (zenoh.CongestionControl.BLOCK, zenoh.Reliability.RELIABLE, True, "lockstep")
    REALTIME = (zenoh.CongestionControl.DROP, zenoh.Reliability.RELIABLE, True, "realtime")
    TELEMETRY = (zenoh.CongestionControl.BLOCK, zenoh.Reliability.RELIABLE, True, "telemetry")


@dataclass(frozen=True)
class BusConfig:
    """Where a session listens and whom it connects to first (Zenoh endpoints such as tcp/127.0.0.1:7447)."""

    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)
    connect: tuple[str, ...] = ()
    identity: Identity | None = None  # secure: mutual TLS with these files and the access control of run_id
    run_id: str = ""
    mode: str = "peer"  # or router: forwards between peers that cannot reach each other (`voltswarm router`)
    lockstep: bool = True  # the transport timeouts of a lockstep run (a silent peer is waited for), else real time's

    @property
    def timeouts(self) -> tuple[int, int]:
        """(lease ms, BLOCK queue close µs) of this session (`voltswarm.runtime.timeouts`)."""
        return (LOCKSTEP_LEASE_MS, LOCKSTEP_BLOCK_CLOSE_US) if self.lockstep else (LEASE_MS, BLOCK_CLOSE_US)

    def zenoh_config(self) -> zenoh.Config:
        c = zenoh.Config()
        secure: tuple[tuple[str, Any], ...] = () if self.identity is None else (
            *((f"transport/link/{k}", v) for k, v in tls_config(self.identity).items()),
            ("access_control", access_control(self.run_id, self.identity.roster)))
        for key, value in (
            ("mode", self.mode),
            ("listen/endpoints", list(self.listen)),
            ("connect/endpoints", list(self.connect)),
            ("scouting/multicast/enabled", False),
            ("scouting/gossip/enabled", True),
            ("scouting/gossip/autoconnect_strategy", AUTOCONNECT),
            ("transport/link/tx/lease", self.timeouts[0]),
            ("transport/link/tx/queue/congestion_control/block/wait_before_close", self.timeouts[1]),
            *secure,
        ):
            c.insert_json5(key, json.dumps(value))
        return c


class RecordedPublisher:
    """A TELEMETRY publisher: zenoh-ext's advanced publisher, whose cache and sequence numbers let the recorder
    recover what a closed transport lost (module docstring), and a second, silent publisher on the same key for
    the matching status the advanced one does not expose (`Bus.wait_matched`)."""

    def __init__(self, session: zenoh.Session, key: str, topic: Topic) -> None:
        cc, rel, express, _ = topic.value
        replies = zenoh.ext.RepliesConfig(congestion_control=cc, express=express)
        self.sender = zenoh.ext.declare_advanced_publisher(
            session, key, congestion_control=cc, reliability=rel, express=express,
            cache=zenoh.ext.CacheConfig(TELEMETRY_CACHE, replies_config=replies),
            sample_miss_detection=zenoh.ext.MissDetectionConfig(heartbeat=None, sporadic_heartbeat=HEARTBEAT_S))
        self.probe = session.declare_publisher(key)  # never puts
        self.key_expr = self.probe.key_expr

    def put(self, payload: bytes) -> None:
        self.sender.put(payload)

    @property
    def matching_status(self) -> Any:
        return self.probe.matching_status


Publisher = zenoh.Publisher | RecordedPublisher  # what `Bus.publisher` declares


class BusError(Exception):
    """The bus could not do what was asked (open, reach a peer, get an answer)."""


class BusClosed(BusError):
    """The session was closed while a mailbox was being read."""


class BusRefused(BusError):
    """The peer that answers a query said no: the asker did something wrong (the text says what)."""


class Mailbox:
    """Everything published under one key prefix, in arrival order: recv() → (key suffix, payload). `ring`: keep
    only the newest `ring` messages (the oldest unread one goes when a new one comes), for a reader that wants
    the newest only; otherwise up to 65 536 are kept unread, and Zenoh's congestion control acts on the rest."""

    def __init__(self, session: zenoh.Session, prefix: str, ring: int = 0) -> None:
        self.session, self.prefix = session, prefix
        self._cut = len(prefix) + 1
        handler: zenoh.handlers.RingChannel[zenoh.Sample] | zenoh.handlers.FifoChannel[zenoh.Sample] = (
            zenoh.handlers.RingChannel(ring) if ring else zenoh.handlers.FifoChannel(FIFO_CAPACITY))
        self._sub = session.declare_subscriber(f"{prefix}/**", handler)
        self._token = secrets.token_bytes(16)  # proves that a signal came from `wake` (see the module docstring)

    def _item(self, sample: zenoh.Sample) -> tuple[str, bytes]:
        suffix = str(sample.key_expr)[self._cut:]
        if suffix[:1] == LOCAL and (sample.attachment is None or sample.attachment.to_bytes() != self._token):
            return FORGED, b""
        return suffix, sample.payload.to_bytes()

    def recv(self) -> tuple[str, bytes]:
        """The next message (blocks); BusClosed once the session is closed."""
        try:
            sample = self._sub.recv()
        except zenoh.ZError as exc:
            raise BusClosed(str(exc)) from None
        return self._item(sample)

    def try_recv(self) -> tuple[str, bytes] | None:
        """The next message if one is there, else None (never blocks)."""
        try:
            sample = self._sub.try_recv()
        except zenoh.ZError as exc:
            raise BusClosed(str(exc)) from None
        return None if sample is None else self._item(sample)

    def poll(self, timeout_s: float) -> tuple[str, bytes] | None:
        """The next message within timeout_s, else None (polls every millisecond: for the end of a run only)."""
        deadline = time.monotonic() + timeout_s
        while True:
            got = self.try_recv()
            if got is not None:
                return got
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.001)

    def wake(self, suffix: str, payload: bytes = b"") -> None:
        """Put a session-local signal into this mailbox (no other peer sees it); `suffix` starts with LOCAL."""
        assert suffix[:1] == LOCAL, suffix
        try:
            self.session.put(f"{self.prefix}/{suffix}", payload, attachment=self._token,
                             allowed_destination=zenoh.Locality.SESSION_LOCAL)
        except zenoh.ZError as exc:
            raise BusClosed(str(exc)) from None


class Bus:
    """One Zenoh session of a process, with the few operations the swarm needs."""

    def __init__(self, config: BusConfig) -> None:
        os.environ.setdefault("ZENOH_RUNTIME", RUNTIME)  # read once, when the first session opens
        try:
            self.session = zenoh.open(config.zenoh_config())
        except zenoh.ZError as exc:
            raise BusError(f"cannot open a Zenoh session (listen {list(config.listen)}, connect "
                           f"{list(config.connect)}): {exc}") from None
        self._keep: list[Any] = []  # declared entities live as long as the bus
        self._interrupted = False  # a plain flag: `interrupt` runs in signal handlers, where a lock could deadlock
        heap.keep_trimmed()  # what Zenoh's buffers held for unread messages goes back to the OS (voltswarm.runtime.heap)

    def interrupt(self) -> None:
        """Make the start-up waits (`wait_matched`, `fetch`) give up at once, from any thread or a signal handler, with
        BusClosed."""
        self._interrupted = True

    def _check_interrupted(self) -> None:
        if self._interrupted:
            raise BusClosed("stopped while starting")

    def close(self) -> None:
        if not self.session.is_closed():
            self.session.close()  # type: ignore[no-untyped-call]

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # -- data ---------------------------------------------------------------------------------------

    def publisher(self, key: str, topic: Topic = Topic.LOCKSTEP) -> Publisher:
        if topic is Topic.TELEMETRY:
            recorded = RecordedPublisher(self.session, key, topic)
            self._keep.append(recorded)
            return recorded
        cc, rel, express, _ = topic.value
        return self.session.declare_publisher(key, congestion_control=cc, reliability=rel, express=express)

    def mailbox(self, prefix: str, ring: int = 0) -> Mailbox:
        """A subscription on everything under `prefix`, read in arrival order (see the module docstring); `ring`:
        only the newest `ring` messages are kept."""
        box = Mailbox(self.session, prefix, ring)
        self._keep.append(box)
        return box

    def subscribe(self, key: str, inbox: Inbox, tag: Any, recover: bool = False) -> None:
        """Every sample on `key` goes into `inbox` as (tag, payload bytes), per publisher in the order it sent them;
        `recover`: from TELEMETRY publishers, with what was missed asked for again (module docstring)."""

        def hand_over(sample: zenoh.Sample) -> None:
            inbox.put((tag, sample.payload.to_bytes()))

        if recover:
            recovery = zenoh.ext.RecoveryConfig(periodic_queries=None, heartbeat=True)
            self._keep.append(zenoh.ext.declare_advanced_subscriber(self.session, key, hand_over, recovery=recovery))
        else:
            self._keep.append(self.session.declare_subscriber(key, hand_over))

    def wait_matched(self, publishers: Sequence[Publisher], timeout_s: float) -> list[str]:
        """Wait until every publisher has a matching subscriber; the keys still unmatched at the timeout
        (BusClosed if interrupted)."""
        deadline = time.monotonic() + timeout_s
        pending = list(publishers)
        while pending and time.monotonic() < deadline:
            self._check_interrupted()
            pending = [p for p in pending if not _matching(p)]
            if pending:
                time.sleep(0.005)
        return [str(p.key_expr) for p in pending]

    def peer_count(self) -> int:
        """How many peers (and routers) this session has a transport to."""
        info = self.session.info
        return len(list(info.peers_zid())) + len(list(info.routers_zid()))

    def wait_unmatched(self, publishers: Sequence[Publisher], timeout_s: float) -> bool:
        """Wait until one of the publishers has no matching subscriber any more; whether one lost them within
        timeout_s. A process back from a SIGSTOP longer than the lease still sees its peers until its session
        has read that they closed their transports: what it sends before then is lost."""
        deadline = time.monotonic() + timeout_s
        while all(_matching(p) for p in publishers):
            self._check_interrupted()
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)
        return True

    # -- presence -----------------------------------------------------------------------------------

    def announce(self, key: str) -> None:
        """Declare a liveliness token: peers watching see this process appear, and disappear with it."""
        self._keep.append(self.session.liveliness().declare_token(key))

    def watch(self, key: str, on_change: Callable[[str, bool], None]) -> None:
        """on_change(key, alive) for every liveliness token under `key` (those already there too)."""

        def changed(sample: zenoh.Sample) -> None:
            on_change(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        self._keep.append(self.session.liveliness().declare_subscriber(key, changed, history=True))

    # -- configuration ------------------------------------------------------------------------------

    def serve(self, key: str, answer: Callable[[str], bytes | str | None]) -> None:
        """Answer queries on `key` (a key expression) with answer(queried key): bytes are the reply, a str an
        error reply (what the asker did wrong), None no reply."""

        def reply(query: zenoh.Query) -> None:
            data = answer(str(query.key_expr))
            if isinstance(data, str):  # text/plain tells it from Zenoh's own errors (a query's timeout)
                query.reply_err(data.encode(), encoding=zenoh.Encoding.TEXT_PLAIN)
            elif data is not None:
                query.reply(query.key_expr, data)

        self._keep.append(self.session.declare_queryable(key, reply))

    def fetch(self, key: str, timeout_s: float) -> bytes:
        """The first answer to a query on `key`, asking again until one comes or the timeout passes (BusClosed if
        interrupted)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self._check_interrupted()
            for reply in self.session.get(key, timeout=min(1.0, max(0.05, deadline - time.monotonic()))):
                if reply.ok is not None:
                    return bytes(reply.ok.payload.to_bytes())
                if reply.err is not None and str(reply.err.encoding) == str(zenoh.Encoding.TEXT_PLAIN):
                    raise BusRefused(reply.err.payload.to_bytes().decode(errors="replace"))
                # any other error is Zenoh's (this attempt timed out on a busy machine): ask again
            time.sleep(0.05)
        raise BusError(f"no answer on {key} within {timeout_s:g} s: is the coordinator of this run up, reachable "
                       "(--connect) and started with the same --run-id?")


def _matching(p: Publisher) -> bool:
    status: Any = p.matching_status  # a MatchingStatus (the type stubs say bool)
    return bool(getattr(status, "matching", status))


@contextmanager
def opened(config: BusConfig) -> Iterator[Bus]:
    """A bus that is always closed, also when the block raises."""
    bus = Bus(config)
    try:
        yield bus
    finally:
        bus.close()
