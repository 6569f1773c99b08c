"""The bus: bytes under keys, and liveliness tokens. Policy (what to send, what a lost peer
means) lives in the processes; a bus only moves payloads.

* :class:`ZenohBus`: Eclipse Zenoh in peer mode, by default on loopback only (multicast and
  gossip scouting off, explicit TCP endpoints): one process listens, the others connect.
* :class:`MemoryBus`: the same contract inside one process, for tests and single-process runs.

Callbacks may run on a bus thread: they must be quick and thread-safe (queue the payload).
"""

from __future__ import annotations

import abc
import json
import os
import re
import threading
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

Callback = Callable[[str, bytes], None]
AliveCallback = Callable[[str, bool], None]  # (key, alive)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


class Bus(abc.ABC):
    """What the control core and the consoles need from a bus."""

    @abc.abstractmethod
    def publish(self, key: str, payload: bytes) -> None:
        """Send ``payload`` under ``key`` (best effort: a slow subscriber drops, never blocks)."""

    @abc.abstractmethod
    def subscribe(self, key: str, callback: Callback) -> None:
        """Call ``callback(key, payload)`` for every payload under ``key`` (``*`` wildcards)."""

    @abc.abstractmethod
    def declare_alive(self, key: str) -> None:
        """Hold a liveliness token under ``key`` until :meth:`close` (or the process dies)."""

    @abc.abstractmethod
    def watch_alive(self, key: str, callback: AliveCallback) -> None:
        """Call ``callback(key, alive)`` when a token under ``key`` appears or disappears,
        including those that exist already."""

    @abc.abstractmethod
    def alive_now(self, key: str) -> set[str]:
        """The keys of the tokens under ``key`` now (a console asks it once, at its start, for
        the names taken)."""

    @abc.abstractmethod
    def close(self) -> None:
        """Withdraw the tokens and subscriptions; the bus is unusable afterwards."""


class MemoryBus(Bus):
    """Every :class:`MemoryBus` made from the same ``hub`` sees the others' payloads."""

    class Hub:
        def __init__(self) -> None:
            self.lock = threading.Lock()
            self.subscribers: dict[str, list[Callback]] = defaultdict(list)
            self.watchers: dict[str, list[AliveCallback]] = defaultdict(list)
            self.tokens: set[str] = set()

    def __init__(self, hub: "MemoryBus.Hub | None" = None) -> None:
        self.hub = hub or MemoryBus.Hub()
        self._tokens: list[str] = []

    def publish(self, key: str, payload: bytes) -> None:
        for callback in self._matching(self.hub.subscribers, key):
            callback(key, payload)

    def subscribe(self, key: str, callback: Callback) -> None:
        with self.hub.lock:
            self.hub.subscribers[key].append(callback)

    def declare_alive(self, key: str) -> None:
        with self.hub.lock:
            self.hub.tokens.add(key)
            self._tokens.append(key)
        self._notify(key, True)

    def watch_alive(self, key: str, callback: AliveCallback) -> None:
        with self.hub.lock:
            self.hub.watchers[key].append(callback)
            existing = [token for token in self.hub.tokens if _matches(key, token)]
        for token in existing:
            callback(token, True)

    def alive_now(self, key: str) -> set[str]:
        with self.hub.lock:
            return {token for token in self.hub.tokens if _matches(key, token)}

    def close(self) -> None:
        for key in self._tokens:
            with self.hub.lock:
                self.hub.tokens.discard(key)
            self._notify(key, False)
        self._tokens.clear()

    def _notify(self, key: str, alive: bool) -> None:
        for callback in self._matching(self.hub.watchers, key):
            callback(key, alive)

    def _matching(self, table: dict, key: str) -> list:
        """The callbacks of ``table`` whose pattern matches ``key``, taken under the lock and
        called outside it (a callback may publish)."""
        with self.hub.lock:
            return [c for pattern, cs in table.items() if _matches(pattern, key) for c in cs]


def _matches(pattern: str, key: str) -> bool:
    """Zenoh's ``*`` (one chunk) and ``**`` (any number of chunks) over ``/``-separated keys."""
    def match(p: list[str], k: list[str]) -> bool:
        if not p:
            return not k
        if p[0] == "**":
            return any(match(p[1:], k[i:]) for i in range(len(k) + 1))
        return bool(k) and (p[0] == "*" or p[0] == k[0]) and match(p[1:], k[1:])
    return match(pattern.split("/"), key.split("/"))


@dataclass(frozen=True)
class Credentials:
    """What a connecting peer presents (Zenoh's user/password authentication)."""

    user: str
    password: str = field(repr=False)


@dataclass(frozen=True)
class UserTable:
    """What a listening peer (the control core) accepts: the users of ``path`` (Zenoh's
    dictionary file, one ``user:password`` per line), of whom only ``operators`` may put
    commands; the others watch (the state, the status) and may put an emergency stop (its own
    key). A peer that is not in the file cannot connect at all."""

    path: Path
    operators: frozenset[str]

    def watchers(self) -> list[str]:
        return sorted(set(read_users(self.path)) - self.operators)


MAX_FILE = 1 << 20  # bytes: a users or password file larger than this is refused unread
_USER = re.compile(r"[A-Za-z0-9_.@-]{1,64}")


def read_users(path: Path) -> list[str]:
    """The user names of a Zenoh dictionary file, checked: every line ``user:password``."""
    text = _small_text(path, "users file")
    users = []
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        user, colon, password = line.partition(":")
        if not (colon and _USER.fullmatch(user) and password):
            raise ValueError(f"{path}: line {number} is not user:password (a user is 1-64 "
                             "letters, digits or _.@-, the password not empty)")
        users.append(user)
    if not users:
        raise ValueError(f"{path}: no users (one user:password per line)")
    return users


def read_password(path: Path) -> str:
    """A password from the first line of ``path`` (a file, so that it is not on the command
    line for every process list to show)."""
    password = _small_text(path, "password file").splitlines()[0:1]
    if not password or not password[0]:
        raise ValueError(f"{path}: the first line must hold the password")
    return password[0]


def _small_text(path: Path, what: str) -> str:
    path = Path(path)
    info = path.stat()
    if info.st_size > MAX_FILE:
        raise ValueError(f"{path}: a {what} of more than {MAX_FILE} bytes is refused")
    if os.name == "posix" and info.st_mode & 0o077:  # as ssh does with a private key
        raise ValueError(f"{path}: a {what} that others may read or write is refused "
                         f"(mode {info.st_mode & 0o777:o}): chmod 600 {path}")
    return path.read_text(encoding="utf-8")


# s: a peer not heard from for this long is gone (its liveliness tokens with it): a lost console
# in control stops a run within it. 1 s lost consoles that were only starved: the browser test
# saw its console "lost" at load averages of 5-9 on 2 cores (software-rendered pages, a second
# console compiling its kernels), in three runs of four.
LEASE_S = 3.0
ALIVE_QUERY_S = 2.0  # s a liveliness query waits for the peers' answers, at most


def zenoh_config(*, listen: str | None = None, connect: str | None = None,
                 lease_s: float = LEASE_S, credentials: Credentials | None = None,
                 users: UserTable | None = None, arm: str = "tdcr"):
    """A peer configuration on explicit endpoints only: no multicast or gossip scouting, so
    nothing leaves the endpoints named (loopback by default). ``lease_s`` bounds how long a
    frozen peer's liveliness token outlives it. ``credentials``: this peer's user and
    password; ``users``: the peers this one accepts, and its access control (Zenoh's own:
    ingress rules deny the watchers' puts on ``ARM/command`` and every liveliness token of
    theirs; see docs/bus.md for what the core checks itself)."""
    import zenoh

    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("peer"))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps([listen] if listen else []))
    config.insert_json5("connect/endpoints", json.dumps([connect] if connect else []))
    config.insert_json5("transport/link/tx/lease", str(int(lease_s * 1000)))
    if credentials is not None:
        config.insert_json5("transport/auth/usrpwd/user", json.dumps(credentials.user))
        config.insert_json5("transport/auth/usrpwd/password", json.dumps(credentials.password))
    if users is not None:
        config.insert_json5("transport/auth/usrpwd/dictionary_file",
                            json.dumps(str(Path(users.path).resolve())))
        watchers = users.watchers()
        if watchers:
            # A deny rule matches a message whose key it *includes*: a put on ARM/* or ARM/**
            # passes this rule, and the core refuses commands on any key but ARM/command
            # itself (app.live.core_process). A watcher needs no token (only taking control
            # does), and one under the operator's name would hide that console's loss.
            config.insert_json5("access_control", json.dumps({
                "enabled": True, "default_permission": "allow",
                "rules": [{"id": "watchers-do-not-command", "permission": "deny",
                           "flows": ["ingress"], "messages": ["put", "delete"],
                           "key_exprs": [f"{arm}/command"]},
                          {"id": "watchers-hold-no-token", "permission": "deny",
                           "flows": ["ingress"], "messages": ["liveliness_token"],
                           "key_exprs": ["**"]}],
                "subjects": [{"id": "watchers", "usernames": watchers}],
                "policies": [{"rules": ["watchers-do-not-command", "watchers-hold-no-token"],
                              "subjects": ["watchers"]}]}))
    return config


class ZenohBus(Bus):
    """Zenoh peer: ``listen`` on an endpoint (the control core) or ``connect`` to one."""

    def __init__(self, *, listen: str | None = None, connect: str | None = None,
                 lease_s: float = LEASE_S, credentials: Credentials | None = None,
                 users: UserTable | None = None, arm: str = "tdcr") -> None:
        import zenoh

        if not (listen or connect):
            raise ValueError("a Zenoh bus needs an endpoint to listen on or to connect to, "
                             f"e.g. {DEFAULT_ENDPOINT}")
        endpoint = listen or connect
        if not re.fullmatch(r"[a-z0-9-]+/.+", endpoint):  # zenoh names the rest
            raise ValueError(f"{endpoint!r} is not a Zenoh endpoint: PROTOCOL/ADDRESS, e.g. "
                             f"{DEFAULT_ENDPOINT}")
        self._zenoh = zenoh
        try:
            self.session = zenoh.open(zenoh_config(listen=listen, connect=connect,
                                                   lease_s=lease_s, credentials=credentials,
                                                   users=users, arm=arm))
        except zenoh.ZError as error:  # e.g. the endpoint is taken by another process
            hint = (" (is another control core listening there? Give this one another "
                    "endpoint with --listen / --bus, or join that core with `tdcr console "
                    f"--no-core --bus {endpoint}`)") if listen else ""
            raise OSError(f"Zenoh could not open a session on {endpoint}: "
                          f"{_without_source_paths(str(error))}{hint}") from None
        self._publishers: dict[str, object] = {}
        self._handles: list[object] = []  # subscribers and tokens: alive while referenced
        self._lock = threading.Lock()

    def publish(self, key: str, payload: bytes) -> None:
        with self._lock:
            publisher = self._publishers.get(key)
            if publisher is None:
                # a command must not be dropped under congestion, an emergency stop least of
                # all (and it goes ahead of everything queued); a state may be, the next one
                # comes a cycle later
                zenoh = self._zenoh
                if key.endswith("/estop"):
                    options = {"congestion_control": zenoh.CongestionControl.BLOCK,
                               "priority": zenoh.Priority.REAL_TIME}
                elif key.endswith("/command"):
                    options = {"congestion_control": zenoh.CongestionControl.BLOCK}
                else:
                    options = {"congestion_control": zenoh.CongestionControl.DROP}
                publisher = self.session.declare_publisher(key, express=True, **options)
                self._publishers[key] = publisher
        publisher.put(payload)

    def subscribe(self, key: str, callback: Callback) -> None:
        def on_sample(sample) -> None:
            callback(str(sample.key_expr), sample.payload.to_bytes())
        self._handles.append(self.session.declare_subscriber(key, on_sample))

    def declare_alive(self, key: str) -> None:
        self._handles.append(self.session.liveliness().declare_token(key))

    def watch_alive(self, key: str, callback: AliveCallback) -> None:
        put = self._zenoh.SampleKind.PUT

        def on_sample(sample) -> None:
            callback(str(sample.key_expr), sample.kind == put)
        self._handles.append(
            self.session.liveliness().declare_subscriber(key, on_sample, history=True))

    def alive_now(self, key: str) -> set[str]:
        # a liveliness query: answered by the peers connected now, within ALIVE_QUERY_S
        replies = self.session.liveliness().get(key, timeout=ALIVE_QUERY_S)
        return {str(reply.ok.key_expr) for reply in replies if reply.ok is not None}

    def close(self) -> None:
        for handle in reversed(self._handles):
            try:
                handle.undeclare()
            except Exception:  # an already-closed session: nothing left to withdraw
                pass
        self._handles.clear()
        try:
            self.session.close()
        except Exception:  # a peer frozen mid-close (LIBRARY-NOTES): the process is ending
            pass


def _without_source_paths(message: str) -> str:
    """Zenoh's error text less the Rust source locations it appends (`` at /path/file.rs:61``),
    which say nothing to an operator; bounded in length."""
    message = re.sub(r"\s+at \S+\.rs:\d+\.?", "", message)
    return message if len(message) <= 300 else message[:297] + "..."
