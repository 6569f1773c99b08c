"""Authenticated access to the core's bus, with Zenoh's own mechanisms (user/password and its
access control): a peer not in the users file cannot connect, a watcher sees the arm and may
stop it but its commands are refused by the bus, an operator commands it.

Every process is stopped by its PID; everything stays on the loopback.
"""

import msgspec
import pytest

from app.bus import Credentials, UserTable, ZenohBus, read_users
from app.messages import EmergencyStop, Mode, Status, TakeControl, decode, encode
from processes import start_core, stop, wait_for


@pytest.fixture
def users(tmp_path):
    path = tmp_path / "users.txt"
    path.write_text("surgeon:op-secret\nstudent:watch-secret\n")
    return path


def test_a_users_file_is_checked_line_by_line(tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text("surgeon:ok\nno password here\n")
    with pytest.raises(ValueError, match=r"bad.txt: line 2 is not user:password"):
        read_users(bad)
    (tmp_path / "empty.txt").write_text("\n\n")
    with pytest.raises(ValueError, match="no users"):
        read_users(tmp_path / "empty.txt")
    table = UserTable(tmp_path / "bad.txt", frozenset({"surgeon"}))
    with pytest.raises(ValueError, match="line 2"):
        table.watchers()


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
        for name, bus in zip(heard, peers):
            bus.subscribe("tdcr/status", lambda key, payload, name=name: heard[name].append(
                decode(payload, expect=Status)))
        student.declare_alive("tdcr/alive/console/student")
        surgeon.declare_alive("tdcr/alive/console/surgeon")
        # a watcher watches: the status reaches it (events; generous safety nets)
        wait_for(lambda: heard["student"] and heard["surgeon"], timeout=300.0,
                 what="the core's status at both authenticated peers", process=core)
        # the watcher asks for control, then stops the arm on the emergency stop's own key: the
        # link keeps their order, so once the stop is seen the request would have been too
        as_console(student, "student", TakeControl())
        as_console(student, "student", EmergencyStop(), key="tdcr/estop")
        wait_for(lambda: heard["surgeon"][-1].mode == Mode.RELAXED, timeout=300.0,
                 what="the watcher's emergency stop", process=core)
        assert heard["surgeon"][-1].operator == ""  # its TakeControl never reached the core
        # the operator commands
        as_console(surgeon, "surgeon", TakeControl())
        wait_for(lambda: heard["surgeon"][-1].operator == "surgeon", timeout=300.0,
                 what="the operator's control", process=core)
        # and the strangers were turned away at the door: no link, not one status
        assert not heard["stranger"] and not heard["wrong"]
        for bus in strangers:
            assert not list(bus.session.info.peers_zid())
    finally:
        for bus in peers:
            bus.close()
        stop(core)
