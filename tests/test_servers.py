"""Every server the project starts listens on the loopback address unless asked
otherwise (Meshcat has no authentication, and the console's page drives the arm):
the bound addresses are read back from /proc/net/tcp and tcp6 (issue 19)."""

import contextlib
import ipaddress
import os
import re
import socket
import urllib.request
from pathlib import Path

import can
import pytest

import optiguide.cli
import optiguide.experiments.console_run as console_run
import optiguide.experiments.hil_run as hil_run
from optiguide.cli import main
from optiguide.servers import is_loopback, make_meshcat

REPOSITORY = Path(__file__).resolve().parents[1]
STATIONARY = REPOSITORY / "diagrams" / "stationary.yaml"
EXPERIMENT_1 = REPOSITORY / "diagrams" / "experiment1.yaml"

needs_proc = pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="reads /proc/net/tcp (Linux)")


# -- the sockets a process listens on, from /proc ------------------------------------

def _process_tree(root: int) -> set[int]:
    """``root`` and its descendants."""
    parents = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            parents[int(entry)] = int(stat.rsplit(")", 1)[1].split()[1])
    tree, grew = {root}, True
    while grew:
        new = {pid for pid, parent in parents.items() if parent in tree} - tree
        tree |= new
        grew = bool(new)
    return tree


def _socket_inodes(pids) -> set[str]:
    inodes = set()
    for pid in pids:
        try:
            fds = os.listdir(f"/proc/{pid}/fd")
        except OSError:
            continue
        for fd in fds:
            try:
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if target.startswith("socket:["):
                inodes.add(target[8:-1])
    return inodes


def _address(hex_address: str, family: int) -> str:
    raw = bytes.fromhex(hex_address)  # 32-bit words in host (little-endian) order
    return socket.inet_ntop(family, b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4)))


def listening(pids=None) -> set[tuple[str, int]]:
    """The (address, port) of every listening TCP socket of the processes ``pids``
    (default: this one), from /proc/net/tcp and /proc/net/tcp6."""
    inodes = _socket_inodes([os.getpid()] if pids is None else pids)
    found = set()
    for table, family in (("tcp", socket.AF_INET), ("tcp6", socket.AF_INET6)):
        path = Path(f"/proc/net/{table}")
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            fields = line.split()
            local, state, inode = fields[1], fields[3], fields[9]
            if state == "0A" and inode in inodes:  # 0A: TCP_LISTEN
                address, port = local.split(":")
                found.add((_address(address, family), int(port, 16)))
    return found


def bound_addresses(port: int) -> set[str]:
    """The addresses this process listens on at ``port``."""
    return {address for address, p in listening() if p == port}


def _loopback(address: str) -> bool:
    return ipaddress.ip_address(address).is_loopback


class _Stop(Exception):
    """Raised by the stand-ins below once they have seen what they check."""


# -- Meshcat ---------------------------------------------------------------------------

@needs_proc
def test_meshcat_listens_on_loopback_by_default_and_prints_a_local_url():
    meshcat = make_meshcat()
    port = meshcat.port()
    addresses = bound_addresses(port)
    assert addresses and all(_loopback(a) for a in addresses), f"Meshcat listens on {addresses}"
    assert meshcat.web_url() == f"http://localhost:{port}"
    with urllib.request.urlopen(meshcat.web_url(), timeout=10) as page:
        assert page.status == 200, "a browser on this machine opens the printed URL"


@needs_proc
@pytest.mark.parametrize("host, expected", [("0.0.0.0", {"0.0.0.0"}), ("127.0.0.1", {"127.0.0.1"})])
def test_meshcat_host_argument_sets_the_bound_address(host, expected):
    meshcat = make_meshcat(host)
    port = meshcat.port()
    assert bound_addresses(port) == expected
    # On every interface the printed URL is still the local one (Drake's own: http://0.0.0.0:...).
    assert meshcat.web_url() == f"http://{'localhost' if host == '0.0.0.0' else host}:{port}"
    with urllib.request.urlopen(meshcat.web_url(), timeout=10) as page:
        assert page.status == 200


def test_the_project_starts_meshcat_only_through_the_factory():
    """One factory for every Meshcat: no module of the package calls Meshcat() itself."""
    direct = []
    for path in sorted((REPOSITORY / "optiguide").rglob("*.py")):
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if re.search(r"\bMeshcat\(", line) and not line.lstrip().startswith("#"):
                direct.append(f"{path.relative_to(REPOSITORY)}:{number}: {line.strip()}")
    assert len(direct) == 1 and direct[0].startswith("optiguide/servers.py:") \
        and direct[0].endswith("return Meshcat(params)"), "\n".join(direct)


@pytest.mark.parametrize("host, loopback", [
    (None, True), ("localhost", True), ("127.0.0.1", True), ("127.0.1.1", True), ("::1", True),
    ("[::1]", True), ("0.0.0.0", False), ("::", False), ("*", False), ("", False), ("192.0.2.7", False),
])
def test_is_loopback(host, loopback):
    assert is_loopback(host) is loopback


# -- the commands' Meshcats ------------------------------------------------------------

def _record_meshcat(seen: dict):
    def fake(*args, meshcat=None, **kwargs):
        seen["port"] = meshcat.port()
        seen["addresses"] = bound_addresses(meshcat.port())
        seen["url"] = meshcat.web_url()
        raise _Stop
    return fake


@needs_proc
@pytest.mark.parametrize("host", [None, "0.0.0.0"])
def test_simulate_host_option_reaches_its_meshcat(monkeypatch, tmp_path, capsys, host):
    import optiguide.experiments.closed_loop as closed_loop

    seen = {}
    monkeypatch.setattr(closed_loop, "run_closed_loop", _record_meshcat(seen))
    with pytest.raises(_Stop):
        main(["simulate", "--scenario", str(EXPERIMENT_1), "--out", str(tmp_path), "--quiet",
              *(["--host", host] if host else [])])
    assert seen["addresses"] == ({"0.0.0.0"} if host else {"127.0.0.1"})
    assert f"http://localhost:{seen['port']}" in capsys.readouterr().out


@needs_proc
@pytest.mark.parametrize("host", [None, "0.0.0.0"])
def test_console_host_option_reaches_its_meshcat(monkeypatch, tmp_path, host):
    seen = {}
    monkeypatch.setattr(console_run, "build_control_diagram", _record_meshcat(seen))
    with pytest.raises(_Stop):
        main(["console", "--scenario", str(STATIONARY), "--out", str(tmp_path),
              *(["--host", host] if host else [])])
    assert seen["addresses"] == ({"0.0.0.0"} if host else {"127.0.0.1"})
    assert seen["url"] == f"http://localhost:{seen['port']}"


@needs_proc
@pytest.mark.parametrize("host", [None, "0.0.0.0"])
def test_preview_host_option_reaches_its_meshcat(monkeypatch, tmp_path, host):
    import optiguide.station as station

    seen = {}
    monkeypatch.setattr(station, "build_station", _record_meshcat(seen))
    with pytest.raises(_Stop):
        main(["preview", "--scenario", str(STATIONARY), "--out", str(tmp_path), "--quiet",
              "--set", "duration=1.0", *(["--host", host] if host else [])])
    assert seen["addresses"] == ({"0.0.0.0"} if host else {"127.0.0.1"})


# -- the console over CAN --------------------------------------------------------------

@pytest.fixture
def no_bus_no_meshcat(monkeypatch):
    """Fails the test if a bus is opened or a Meshcat or a console is started."""
    def forbidden(what):
        def fail(*args, **kwargs):
            raise AssertionError(f"{what} before the host was checked")
        return fail
    monkeypatch.setattr(can.BusABC, "__init__", forbidden("a CAN bus opened"))
    monkeypatch.setattr(hil_run, "real_time_can_side", forbidden("the CAN side started"))
    monkeypatch.setattr(hil_run, "warm_up", forbidden("the kernels warmed up"))
    monkeypatch.setattr(optiguide.cli, "make_meshcat", forbidden("a Meshcat started"))
    monkeypatch.setattr(console_run, "make_meshcat", forbidden("a Meshcat started"))
    monkeypatch.setattr(console_run, "Console", forbidden("the console built"))


@pytest.mark.parametrize("interface, host", [("socketcan", "0.0.0.0"), ("virtual", "0.0.0.0"),
                                             ("pcan", "::"), ("socketcan", "192.0.2.7")])
def test_console_over_can_refuses_a_remote_host(no_bus_no_meshcat, tmp_path, capsys, interface, host):
    code = main(["console", "--scenario", str(STATIONARY), "--out", str(tmp_path),
                 "--interface", interface, "--channel", "can0", "--host", host])
    captured = capsys.readouterr()
    assert code == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("optiguide: error:") and f"--host {host}" in lines[0]
    assert "--allow-remote-operator" in lines[0] and "Traceback" not in captured.err
    assert captured.out == ""


@pytest.fixture
def can_side_stopped(monkeypatch):
    """The console gets past the host check and stops (``_Stop``) where it would open the
    CAN side: no warm-up, no bus."""
    def can_side(*args, **kwargs):
        raise _Stop

    monkeypatch.setattr(hil_run, "warm_up", lambda scenario: None)
    monkeypatch.setattr(hil_run, "real_time_can_side", can_side)


def test_console_over_can_with_allow_remote_operator_warns_naming_the_address(can_side_stopped, tmp_path, capsys):
    with pytest.raises(_Stop):
        main(["console", "--scenario", str(STATIONARY), "--out", str(tmp_path), "--interface", "virtual",
              "--host", "0.0.0.0", "--allow-remote-operator"])
    err = capsys.readouterr().err
    assert err.count("WARNING") == 1 and "0.0.0.0" in err and "jog the arm" in err, err


@pytest.mark.parametrize("host", [None, "127.0.0.1", "localhost", "::1"])
def test_console_over_can_on_loopback_needs_no_flag(can_side_stopped, tmp_path, capsys, host):
    with pytest.raises(_Stop):
        main(["console", "--scenario", str(STATIONARY), "--out", str(tmp_path), "--interface", "virtual",
              *(["--host", host] if host else [])])
    assert capsys.readouterr().err == ""


def test_check_operator_host_policy():
    check = console_run.check_operator_host
    assert check(None, "socketcan") == "localhost"
    assert check("0.0.0.0", "simulated") == "0.0.0.0", "the simulated cell may be shown to the network"
    with pytest.raises(console_run.OperatorHostRefused, match="0.0.0.0"):
        check("0.0.0.0", "socketcan")
    warnings = []
    assert check("0.0.0.0", "socketcan", allow_remote_operator=True, warn=warnings.append) == "0.0.0.0"
    assert len(warnings) == 1 and "0.0.0.0" in warnings[0]


# -- the Dask LocalCluster -------------------------------------------------------------

@needs_proc
@pytest.mark.parametrize("host", [None, "0.0.0.0"])
def test_dask_local_cluster_listens_on_loopback_by_default(host):
    pytest.importorskip("distributed")
    from optiguide.experiments.sweep import open_executor

    tree = _process_tree(os.getpid())
    before = listening(tree)
    with contextlib.ExitStack() as stack:
        executor = stack.enter_context(open_executor(2, "local") if host is None
                                       else open_executor(2, "local", host=host))
        assert executor.submit(sum, [1, 2]).result(timeout=60) == 3
        opened = listening(_process_tree(os.getpid())) - before
        scheduler_port = int(executor._client.scheduler.address.rsplit(":", 1)[1])
    # The scheduler (and its HTTP endpoints), two nannies and two workers.
    assert len(opened) >= 5, opened
    assert scheduler_port in {port for _, port in opened}
    addresses = {address for address, _ in opened}
    if host is None:
        assert all(_loopback(a) for a in addresses), f"the LocalCluster listens on {sorted(opened)}"
    else:
        assert addresses == {"0.0.0.0"}, sorted(opened)
