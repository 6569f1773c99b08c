"""Authenticated access to the core's bus, with Zenoh's own mechanisms (user/password and its
access control): a peer not in the users file cannot connect, a watcher sees the arm and may
stop it but its commands are refused by the bus, an operator commands it.

Every process is stopped by its PID; everything stays on the loopback.
"""

import msgspec
import pytest

from app.wire.bus import Credentials, UserTable, ZenohBus, read_password, read_users
from app.wire.messages import (EmergencyStop, Mode, ProtocolError, Status, TakeControl, decode,
                               encode)
from processes import start_core, stop, wait_for


@pytest.fixture
def users(tmp_path):
    path = tmp_path / "users.txt"
    path.write_text("surgeon:op-secret\nstudent:watch-secret\n")
    path.chmod(0o600)
    return path


def test_a_users_file_is_checked_line_by_line(tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text("surgeon:ok\nno password here\n")
    bad.chmod(0o600)
    with pytest.raises(ValueError, match=r"bad.txt: line 2 is not user:password"):
        read_users(bad)
    (tmp_path / "empty.txt").write_text("\n\n")
    (tmp_path / "empty.txt").chmod(0o600)
    with pytest.raises(ValueError, match="no users"):
        read_users(tmp_path / "empty.txt")
    table = UserTable(tmp_path / "bad.txt", frozenset({"surgeon"}))
    with pytest.raises(ValueError, match="line 2"):
        table.watchers()


def test_a_users_or_password_file_others_may_read_is_refused(tmp_path, users):
    users.chmod(0o640)
    with pytest.raises(ValueError, match=r"others may read or write is refused \(mode 640\)"):
        read_users(users)
    secret = tmp_path / "password.txt"
    secret.write_text("op-secret\n")
    secret.chmod(0o604)
    with pytest.raises(ValueError, match="chmod 600"):
        read_password(secret)
    secret.chmod(0o600)
    assert read_password(secret) == "op-secret"


def peer(endpoint: str, user: str | None = None, password: str = "") -> ZenohBus:
    credentials = None if user is None else Credentials(user, password)
    return ZenohBus(connect=endpoint, credentials=credentials)


def as_console(bus: ZenohBus, name: str, command, key: str = "tdcr/command") -> None:
    bus.publish(key, encode(msgspec.structs.replace(command, console=name)))


def test_only_authenticated_peers_connect_and_only_operators_command(tmp_path, users):
    core, endpoint = start_core(tmp_path, "--users", str(users), "--operators", "surgeon")
    peers = []
    try:
        # first the ones the core must turn away: they have had as long as the others below
        strangers = [peer(endpoint), peer(endpoint, "surgeon", "wrong password")]
        student, surgeon = peer(endpoint, "student", "watch-secret"), peer(endpoint, "surgeon",
                                                                            "op-secret")
        peers = [*strangers, student, surgeon]
        heard = {name: [] for name in ("stranger", "wrong", "student", "surgeon")}
        other = {name: [] for name in heard}  # what came on the status key and was not one

        def listen(key, payload, name):
            try:
                heard[name].append(decode(payload, expect=Status))
            except ProtocolError:  # e.g. a peer's own put on a wildcard, delivered locally
                other[name].append(key)

        for name, bus in zip(heard, peers):
            bus.subscribe("tdcr/status", lambda key, payload, name=name: listen(key, payload,
                                                                                name))
        student.declare_alive("tdcr/alive/console/student")
        surgeon.declare_alive("tdcr/alive/console/surgeon")
        # a watcher watches: the status reaches it (events; generous safety nets)
        wait_for(lambda: heard["student"] and heard["surgeon"], timeout=300.0,
                 what="the core's status at both authenticated peers", process=core)
        # the watcher asks for control, on the command key and on wildcards that include it
        # (the access control's deny rule does not match those: the core refuses them), then
        # stops the arm on the emergency stop's own key: the link keeps their order, so once
        # the stop is seen the requests would have been too
        refused = "': commands are taken on 'tdcr/command' only"
        for wildcard in ("tdcr/*", "tdcr/**", "tdcr/command/**"):
            student.session.put(wildcard, encode(msgspec.structs.replace(TakeControl(),
                                                                         console="student")))
            wait_for(lambda: any(f"'{wildcard}{refused}" in s.message for s in heard["surgeon"]),
                     timeout=300.0, what=f"the core's refusal of a command on {wildcard}",
                     process=core)
        as_console(student, "student", TakeControl())
        as_console(student, "student", EmergencyStop(), key="tdcr/estop")
        wait_for(lambda: heard["surgeon"][-1].mode == Mode.RELAXED,
                 timeout=300.0, what="the watcher's emergency stop", process=core)
        said = [s.message for s in heard["surgeon"]]
        assert heard["surgeon"][-1].operator == ""
        # a TakeControl that reached the core would be answered naming the student, whether
        # granted or refused (its token is denied too)
        assert not any("student" in m for m in said), said
        assert not other["surgeon"]  # the core does not pass one peer's puts on to another
        # the operator commands
        as_console(surgeon, "surgeon", TakeControl())
        wait_for(lambda: heard["surgeon"][-1].operator == "surgeon", timeout=300.0,
                 what="the operator's control", process=core)
        # a watcher holding a token under the operator's name cannot hide that console's loss
        student.declare_alive("tdcr/alive/console/surgeon")
        surgeon.close()
        wait_for(lambda: heard["student"][-1].operator == "", timeout=300.0,
                 what="the core to see the operator's console lost", process=core)
        assert "console surgeon, in control, lost" in heard["student"][-1].message
        # and the strangers were turned away at the door: no link, not one status
        assert not heard["stranger"] and not heard["wrong"]
        for bus in strangers:
            assert not list(bus.session.info.peers_zid())
    finally:
        for bus in peers:
            bus.close()
        stop(core)
