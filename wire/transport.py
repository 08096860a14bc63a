"""Zenoh transport shared by every process: sessions, timestamped puts, queued subscriptions,
liveliness. Thin: all message content lives in :mod:`wire.protocol`.

A process opens one session (``Node``) that connects to the run's endpoint (the launcher's
embedded router on loopback, or a router given with ``--connect``), with multicast
scouting off. Every put carries a Zenoh timestamp from the session's hybrid logical clock.
Subscriptions deliver each sample, as a ``Received``, to anything with a ``put``: a
``queue.Queue`` or a process's mailbox (wire.mailbox), which files it in the callback.
Queryables answer a restarted peer with the last payload received on a key.
"""

from __future__ import annotations

import json
import os
import queue
import socket
import sys
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass
from typing import Any

import zenoh

from wire.auth import tag
from wire.bundle import (
    UNDECODABLE,
    BundleError,
    for_plant,
    host_key,
    only_recorded,
    plant_to_host_key,
)
from wire.bundle import pack as pack_bundle
from wire.bundle import unpack as unpack_bundle
from wire.profiling import profiled
from wire.protocol import ROOT, Message, check_id, encode
from wire.supervision import supervised

CONNECT_TIMEOUT_S = 4.0  # an endpoint nobody answers on fails the session this fast
SETTLE_S = 0.5  # a new session has heard the router's liveliness tokens by then
PROOF_WAIT_S = 5.0  # longest wait to see a token known to exist (the launcher's)
NOTHING_HELD = b"eagc: nothing received on this key"  # serve_latest's answer without data
LIVE_QUIET_ANSWERS = 3  # liveliness answers in a row with no new name end a query
LIVE_REPLIES = 1 << 16  # room for every token of a run in one liveliness query
CLOSE_LINGER_S = 0.1  # an interrupted process's session stays open this long after its last put


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """A loopback TCP endpoint with a port no one listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return f"tcp/{host}:{s.getsockname()[1]}"


def session_config(connect: list[str] | None = None, listen: list[str] | None = None,
                   mode: str = "peer") -> zenoh.Config:
    """Zenoh configuration: explicit endpoints only, no multicast scouting. With
    ``EAGC_ZENOH_CONFIG`` set, that file (TLS certificates, access control...) is the base."""
    base = os.environ.get("EAGC_ZENOH_CONFIG")
    conf = zenoh.Config.from_file(base) if base else zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if mode == "router":  # nothing to scout: do not wait the default 500 ms for it
        conf.insert_json5("scouting/delay", "0")
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
        conf.insert_json5("connect/timeout_ms", json.dumps(int(CONNECT_TIMEOUT_S * 1000)))
        conf.insert_json5("connect/exit_on_failure", "true")  # no session without a router
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    return conf


class UnreachableError(RuntimeError):
    """No Zenoh router answered on the endpoint (the text names it)."""


class IdentityError(RuntimeError):
    """A process of that name is already live on the run (the text names it)."""


def open_session(conf: zenoh.Config, endpoint: str) -> zenoh.Session:
    """``zenoh.open``; an endpoint that does not answer within CONNECT_TIMEOUT_S is an
    UnreachableError naming it."""
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        raise UnreachableError(f"cannot reach a Zenoh router at {endpoint} within "
                               f"{CONNECT_TIMEOUT_S:g} s ({str(exc).split(' at ')[0]})") from None


def probe(endpoint: str) -> None:
    """Open and close a session on ``endpoint``: an UnreachableError naming it if no
    router answers within CONNECT_TIMEOUT_S."""
    open_session(session_config(connect=[endpoint]), endpoint).close()


def alive_key(run_id: str, process: str) -> str:
    """Liveliness token key of a process named like 'gen/G1', 'area/1', 'plant'."""
    return f"{ROOT}/{check_id('run id', run_id)}/alive/{process}"


def timestamp_ns(sample: zenoh.Sample) -> int:
    """The sender's Zenoh timestamp of a sample in ns since the UNIX epoch (0 if none)."""
    ts = sample.timestamp
    return 0 if ts is None else int(ts.get_time_as_ntp64().as_nanos())


@dataclass
class Received:
    key: str
    payload: bytes
    sent_ns: int  # sender's Zenoh timestamp (0: not asked for, see Node.subscribe)
    recv_ns: int  # local receive time (time.time_ns)
    attachment: bytes | None = None  # run nonce, then the HMAC tag if the run is signed


def attachment_of(nonce: bytes | None, tag_bytes: bytes | None) -> bytes | None:
    """A sample's attachment: the run nonce, then the HMAC tag (each when there is one)."""
    if nonce is None:
        return tag_bytes
    return nonce if tag_bytes is None else nonce + tag_bytes


class Node:
    """One process's Zenoh session with its publishers, subscriptions and liveliness token."""

    def __init__(self, endpoint: str, run_id: str, process: str, mode: str = "peer",
                 auth_key: str | None = None, express: bool = False,
                 nonce: str | None = None, host: HostSession | None = None):
        self.run_id = check_id("run id", run_id)
        self.process = process
        self.endpoint = endpoint
        # express: every put leaves at once (real time: latency); otherwise Zenoh batches
        # what is queued (lock-step: throughput, measured faster on two cores)
        self.express = express
        self.auth_key = auth_key  # sign every put with HMAC-SHA256 (wire.auth)
        # the run nonce (hex) heads every put's attachment; receivers drop other nonces
        self.nonce = None if nonce is None else bytes.fromhex(nonce)
        self.session = None
        # a hosted agent shares its host's session (agents.host): its own name, token,
        # publishers and subscriptions on it; closing the node leaves the session open
        self.host = host
        if host is None:
            self.session = open_session(session_config(connect=[endpoint], mode=mode),
                                        endpoint)
            self.opened = time.monotonic()
        else:
            self.session, self.opened = host.session, host.opened
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._subs: list[Any] = []
        self._routes: list[tuple[str, Any]] = []  # hosted: (key, receiver) on its host
        self._token = None
        self.sent = 0

    # lifetime -------------------------------------------------------------------------
    def __enter__(self) -> Node:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        try:
            if exc_type is not None and self.host is None and self.sent:
                # ended by an exception (Ctrl-C, SIGTERM): a session closed at once drops
                # what it has not yet put on the wire (a stopped plant's last grid message:
                # measured); a normal end waits for the recorder instead
                # (wire.process.await_recording)
                time.sleep(CLOSE_LINGER_S)
        finally:  # closed even if a signal cuts the linger short
            self.close()

    def close(self) -> None:
        """Undeclare everything, then close the session (an open one can hang exit)."""
        if self.session is None:
            return
        try:
            if self._token is not None:
                self._token.undeclare()
                self._token = None
            for key, receiver in self._routes:
                self.host.unroute(key, receiver)  # type: ignore[union-attr]
            self._routes.clear()
            for s in self._subs:
                s.undeclare()
            for p in self._pubs.values():
                p.undeclare()
            self._subs.clear()
            self._pubs.clear()
        finally:  # whatever an undeclaration raised: the session's threads end with it
            if self.host is None:
                self.session.close()
            self.session = None

    def announce(self, patience_s: float = 0.0, unique: bool = True) -> None:
        """Declare this process's liveliness token (after its subscriptions exist). If a
        process of the same name holds it already (for ``patience_s``: a restarted process
        waits for its killed life's token to vanish), an IdentityError (``unique=False``:
        not checked, e.g. on a router of this process's own)."""
        key = alive_key(self.run_id, self.process)
        if not unique:
            self._token = self.session.liveliness().declare_token(key)
            return
        deadline = time.monotonic() + patience_s
        # under eagc run the launcher's token is there first: seeing it proves this session
        # has heard the router's tokens
        proof = "launcher" if supervised() and self.process != "launcher" else None
        query = f"{ROOT}/{self.run_id}/alive/**"
        if self.host is not None:  # hosted: the host's session has heard the tokens once;
            self.host.settle(self, proof)  # then each agent asks for its own name only
            query, proof = key, None
        while self.process in self.live(query, proof):
            if time.monotonic() >= deadline:
                raise IdentityError(f"another {self.process} is already live on run "
                                    f"{self.run_id} at {self.endpoint} (it holds {key}); "
                                    "refusing to start a second one")
            time.sleep(0.05)
        self._token = self.session.liveliness().declare_token(key)

    def live(self, key_expr: str, proof: str | None = None) -> list[str]:
        """The process names holding liveliness tokens under ``key_expr`` now. A session just
        opened has not yet heard the router's tokens (its first queries come back empty,
        measured: for 2-8 ms), so an empty answer is asked again until the session has been
        open SETTLE_S; with ``proof`` (a name known to be live), until that one is seen (at
        most PROOF_WAIT_S)."""
        prefix = f"{ROOT}/{self.run_id}/alive/"
        until = self.opened + (SETTLE_S if proof is None else PROOF_WAIT_S)
        names: set[str] = set()
        quiet = 0  # answers in a row that added no name
        while True:
            # a channel that holds every reply: with the default one (256) a run of more
            # processes got a truncated answer, or the get never returned (measured)
            replies = self.session.liveliness().get(
                key_expr, timeout=2.0, handler=zenoh.handlers.FifoChannel(LIVE_REPLIES))
            new = {str(r.ok.key_expr).removeprefix(prefix) for r in replies
                   if r.ok is not None} - names
            names |= new
            quiet = 0 if new else quiet + 1
            # one answer can hold part of the tokens (measured with 500: 189-500 of them),
            # so the names are the union of answers until LIVE_QUIET_ANSWERS add nothing
            found = bool(names) if proof is None else proof in names
            if (found and quiet >= LIVE_QUIET_ANSWERS) or (
                    not found and time.monotonic() >= until):
                return sorted(names)
            if not names:
                time.sleep(0.01)

    # publishing -----------------------------------------------------------------------
    def put(self, key: str, msg: Message) -> bytes:
        data = encode(msg)
        self.put_bytes(key, data)
        return data

    def put_bytes(self, key: str, data: bytes) -> None:
        attachment = attachment_of(self.nonce, tag(self.auth_key, key, data)
                                   if self.auth_key else None)
        # a hosted agent, inside a delivery: into its host's bundle (and, for an agent on
        # the same host, into its mailbox), sent once the delivery is handled
        if self.host is not None and self.host.collect(key, data, attachment):
            self.sent += 1
            return
        self._publisher(key).put(data, timestamp=self.session.new_timestamp(),
                                 attachment=attachment)
        self.sent += 1

    def _publisher(self, key: str) -> zenoh.Publisher:
        pub = self._pubs.get(key)
        if pub is None:
            pub = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK, express=self.express,
                reliability=zenoh.Reliability.RELIABLE)
            self._pubs[key] = pub
        return pub

    def put_bundle(self, bundle_key: str, items: list[tuple[str, bytes]]) -> None:
        """Publish several messages ((key, payload)) in one sample on ``bundle_key``
        (wire.bundle), each with the attachment it would have had alone."""
        auth, nonce = self.auth_key, self.nonce
        data = pack_bundle([(k, d, attachment_of(nonce, tag(auth, k, d) if auth else None))
                            for k, d in items])
        self._publisher(bundle_key).put(data, timestamp=self.session.new_timestamp(),
                                        attachment=nonce)
        self.sent += len(items)

    # receiving ------------------------------------------------------------------------
    def subscribe(self, key_expr: str, q: queue.Queue | None = None,
                  sent_times: bool = False) -> queue.Queue:
        """Deliver every sample on ``key_expr`` into a queue of :class:`Received`; with
        ``sent_times`` each carries its sender's timestamp (the recorder keeps it; a
        control process does not unpack it on its hot path)."""
        q = q if q is not None else queue.Queue()
        exact = None if "*" in key_expr or "$" in key_expr else key_expr  # one key: its name
        # only a node that checks the run nonce or the signatures reads the attachment
        signed = self.auth_key is not None or self.nonce is not None

        def on_sample(sample: zenoh.Sample) -> None:
            recv_ns = time.time_ns()  # first: the arrival, not the unpacking
            att = sample.attachment if signed else None
            q.put(Received(exact or str(sample.key_expr), sample.payload.to_bytes(),
                           timestamp_ns(sample) if sent_times else 0,
                           recv_ns, None if att is None else att.to_bytes()))

        callback = on_sample
        if self.host is not None:  # what the agent sends while handling it is bundled
            host = self.host
            callback = lambda sample: host.handle(on_sample, sample)  # noqa: E731
            if exact is not None:  # agents on the same host hand it over in memory
                host.route(exact, q)
                self._routes.append((exact, q))
        self._subs.append(self.session.declare_subscriber(key_expr, profiled(callback)))
        return q

    def ours(self, item: Received) -> bool:
        """The sample carries this run's nonce (always true for a node without one)."""
        return self.nonce is None or (item.attachment is not None
                                      and item.attachment.startswith(self.nonce))

    def serve_latest(self, key_expr: str, lookup) -> None:
        """Answer queries on ``key_expr`` with ``lookup(key)``: the last payload this process
        received on that key (how a restarted peer re-synchronises its state)."""

        def on_query(query: zenoh.Query) -> None:
            key = str(query.key_expr)
            data = lookup(key)
            if data is not None:
                query.reply(key, data)
            else:  # a definite "nothing received on it", unlike no answer at all
                query.reply_err(NOTHING_HELD)

        self._subs.append(self.session.declare_queryable(key_expr, on_query))

    def ask(self, key: str, timeout_s: float = 1.0) -> bytes | bool | None:
        """One query on ``key`` (see ``serve_latest``): the payload a peer holds, None if
        the peer says it holds none, False if no peer answered within ``timeout_s``."""
        for reply in self.session.get(key, timeout=timeout_s):
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
            if reply.err is not None and reply.err.payload.to_bytes() == NOTHING_HELD:
                return None
        return False

    def fetch(self, key: str, patience_s: float = 10.0, timeout_s: float = 1.0) -> bytes | None:
        """The payload a peer holds for ``key`` (see ``serve_latest``); None if it holds none.
        Asked again until a peer answers: a session just opened may not yet route the
        query to the holder's queryable. None, with a line on stderr, after ``patience_s``."""
        deadline = time.monotonic() + patience_s
        while (answer := self.ask(key, timeout_s)) is False:
            if time.monotonic() > deadline:
                print(f"{self.process}: no peer answered for {key} within {patience_s:g} s; "
                      "starting from rest", file=sys.stderr, flush=True)
                return None
            time.sleep(0.05)
        return answer

    def watch_liveliness(self, key_expr: str, q: queue.Queue | None = None) -> queue.Queue:
        """Queue of (process name, alive: bool, wall time ns) for tokens under ``key_expr``."""
        q = q if q is not None else queue.Queue()
        prefix = f"{ROOT}/{self.run_id}/alive/"

        def on_token(sample: zenoh.Sample) -> None:
            name = str(sample.key_expr).removeprefix(prefix)
            q.put((name, sample.kind == zenoh.SampleKind.PUT, time.time_ns()))

        self._subs.append(self.session.liveliness().declare_subscriber(key_expr, on_token,
                                                                       history=True))
        return q


class HostSession:
    """One Zenoh session that several hosted agents of one process share (each through a
    ``Node(..., host=...)`` of its own name); closed by the host when all are done.

    It watches the run's liveliness tokens once for all of them (``wait_alive``): a
    subscription per agent would deliver every token to every agent, agents squared."""

    def __init__(self, endpoint: str, run_id: str, name: str | None = None,
                 nonce: str | None = None):
        self.endpoint, self.run_id = endpoint, run_id
        self.session = open_session(session_config(connect=[endpoint]), endpoint)
        self.opened = time.monotonic()
        # bundles (wire.bundle): what the plant sends this host's agents in one put, and
        # what its agents send while handling one delivery, in one put
        self.nonce = None if nonce is None else bytes.fromhex(nonce)
        self._routes: dict[str, list[Any]] = {}  # exact key -> hosted receivers of it
        self._local = threading.local()  # the delivery being handled on this thread
        self.rejected: Counter[str] = Counter()
        self._bundle_pub = self._bundle_sub = None
        if name is not None:
            # express: put at once, not batched. Batched, a bundle put from one Zenoh thread
            # reached the recorder after later ones put from another (measured: 3 of 17
            # impaired five_bus runs with a host per area recorded a u out of order; 0 of 10
            # express), though the plant got it in time
            self._bundle_pub = self.session.declare_publisher(
                host_key(run_id, name), congestion_control=zenoh.CongestionControl.BLOCK,
                express=True, reliability=zenoh.Reliability.RELIABLE)
            self._bundle_sub = self.session.declare_subscriber(
                plant_to_host_key(run_id, name),
                profiled(lambda sample: self.handle(self._on_bundle, sample)))
        self.settled = False  # the launcher's token seen: the router's tokens are heard
        self.alive: set[str] = set()
        self.gone: set[str] = set()
        self.changed = threading.Condition()
        prefix = f"{ROOT}/{run_id}/alive/"

        def on_token(sample: zenoh.Sample) -> None:
            name = str(sample.key_expr).removeprefix(prefix)
            with self.changed:
                if sample.kind == zenoh.SampleKind.PUT:
                    self.alive.add(name)
                else:
                    self.alive.discard(name)
                    self.gone.add(name)
                self.changed.notify_all()

        self._watch = self.session.liveliness().declare_subscriber(f"{prefix}**", on_token,
                                                                   history=True)

    def settle(self, node: Node, proof: str | None) -> None:
        """Once per host: wait until the session has heard the router's tokens (``proof``)."""
        if not self.settled:
            node.live(alive_key(self.run_id, "**"), proof)
            self.settled = True

    def wait_alive(self, names: list[str], timeout_s: float) -> tuple[list[str], list[str]]:
        """Block until every name holds its token; ([], []) or, after ``timeout_s``, the
        names that never came and those that came and went."""
        with self.changed:
            if self.changed.wait_for(lambda: set(names) <= self.alive, timeout_s):
                return [], []
            missing = set(names) - self.alive
            return sorted(missing - self.gone), sorted(missing & self.gone)

    # bundles and in-memory hand-over ---------------------------------------------------
    def route(self, key: str, receiver: Any) -> None:
        """A hosted agent receives ``key`` (its ``put`` takes a Received)."""
        self._routes.setdefault(key, []).append(receiver)

    def unroute(self, key: str, receiver: Any) -> None:
        held = self._routes.get(key, [])
        if receiver in held:
            held.remove(receiver)

    def handle(self, fn, arg: Any) -> None:
        """Run a delivery ``fn(arg)`` on this thread collecting what the hosted agents
        send meanwhile (``collect``); then put it as one bundle and hand the messages for
        agents on this host to them, which may send more (bundled again), until none is
        left. A delivery inside another one is part of it."""
        local = self._local
        if getattr(local, "out", None) is not None:
            fn(arg)
            return
        local.out, local.handover = [], deque()
        try:
            fn(arg)
            while True:
                if local.out:
                    self._put_bundle(local.out)
                    local.out = []
                if not local.handover:
                    break
                receiver, item = local.handover.popleft()
                receiver.put(item)
        finally:
            local.out = local.handover = None

    def collect(self, key: str, data: bytes, attachment: bytes | None) -> bool:
        """Inside ``handle``: bundle a hosted agent's message for the plant or for an
        agent on this host (queued for it too); False otherwise (it is put alone)."""
        out = getattr(self._local, "out", None)
        if out is None or self._bundle_pub is None:
            return False
        receivers = self._routes.get(key)
        if not receivers and not (for_plant(key) or only_recorded(key)):
            return False
        out.append((key, data, attachment))
        if receivers:
            now = time.time_ns()
            for r in receivers:
                self._local.handover.append((r, Received(key, data, 0, now, attachment)))
        return True

    def _put_bundle(self, items: list[tuple[str, bytes, bytes | None]]) -> None:
        self._bundle_pub.put(pack_bundle(items), timestamp=self.session.new_timestamp(),
                             attachment=self.nonce)

    def _on_bundle(self, sample: zenoh.Sample) -> None:
        """The plant's bundle for this host: each message to the agents that receive it."""
        recv_ns = time.time_ns()
        try:
            items = unpack_bundle(sample.payload.to_bytes())
        except BundleError:
            self.rejected[UNDECODABLE] += 1
            return
        for key, data, att in items:
            for r in self._routes.get(key, ()):
                r.put(Received(key, data, 0, recv_ns, att))

    def close(self) -> None:
        if self.session is not None:
            self._watch.undeclare()
            for d in (self._bundle_sub, self._bundle_pub):
                if d is not None:
                    d.undeclare()
            self.session.close()
            self.session = None


def open_router(endpoint: str, connect: list[str] | None = None) -> zenoh.Session:
    """An embedded Zenoh router listening on ``endpoint`` (no external daemon needed);
    ``connect``: the routers of other sites it joins (eagc.deployment)."""
    try:
        conf = session_config(listen=[endpoint], mode="router")
        if connect:  # other sites' routers: keep trying (they may start after this one)
            conf.insert_json5("connect/endpoints", json.dumps(connect))
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        raise UnreachableError(f"cannot listen on {endpoint} ({str(exc).split(' at ')[0]})") from None


def run_router(endpoint: str, connect: list[str] | None = None) -> int:
    """A router process (a site's router in its network namespace): serve until stopped."""
    router = open_router(endpoint, connect)
    try:
        while True:
            time.sleep(3600)
    finally:
        router.close()
