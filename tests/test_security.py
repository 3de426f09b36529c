"""Secure mode (README: Secure mode): TLS with mutual authentication, one certificate per identity
(tools/certs.py) and the router's access control (shared/security.py). Every test runs on a private
bus with certificates issued into pytest's tmp directory; the default local mode is checked to stay
zero-config and on loopback."""

from __future__ import annotations

import ipaddress
import json
import re
import subprocess
import threading
import time
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import tomli_w
import zenoh

from shared import config as config_mod
from shared import nodes, rmw, security, topics
from shared.bus import Bus, tls_files, zenoh_config
from shared.config import DEFAULT_CONFIG, ROOT, BusConfig, ConfigError, TlsConfig
from shared.goal_client import send_goal
from shared.messages import Header, JointCommand, JointState, MotionStatus, MoveGoal
from shared.recording.summary import summarize
from tests.conftest import Service, wait_until
from tools.lib import pki as certs_mod
from tools.lib.launcher import Launcher, run_goal
from tools.lib.variants import free_port, write_variant

SECURE = ROOT / "shared" / "config" / "secure.toml"
WAIT_S = 20.0          # bound on every wait for something that should happen
QUIET_S = 1.5          # how long a session without the right credentials is watched for anything at all


@pytest.fixture(scope="module")
def cert_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("certs")
    certs_mod.generate(d)
    return d


def secure_bus(cert_dir: Path, port: int, **extra: Any) -> dict[str, Any]:
    return {"mode": "client", "connect": [f"tls/127.0.0.1:{port}"], "router_listen": [f"tls/127.0.0.1:{port}"],
            "tls": {"enabled": True, "ca": str(cert_dir / "ca.pem"), "certs": str(cert_dir), "acl": True}, **extra}


def secure_variant(directory: Path, cert_dir: Path, overrides: dict[str, Any] | None = None) -> Path:
    port = free_port()
    over = {"bus": secure_bus(cert_dir, port, await_services=[], wait_timeout_s=WAIT_S)} | (overrides or {})
    return write_variant(directory, over, "secure.toml", base=SECURE)


def raw_session_config(mode: str, endpoint: str, tls: dict[str, Any]) -> zenoh.Config:
    """A hand-made session, as an outsider would write it: not through shared.bus."""
    zc = zenoh.Config()
    zc.insert_json5("mode", json.dumps(mode))
    zc.insert_json5("connect/endpoints", json.dumps([endpoint]))
    zc.insert_json5("scouting/multicast/enabled", "false")
    if mode == "peer":
        zc.insert_json5("listen/endpoints", "[]")
    for k, v in tls.items():
        zc.insert_json5(f"transport/link/tls/{k}", json.dumps(v))
    return zc


class SimDiag:
    """The sim's diagnostics as they arrive: (arrival time, key -> value)."""

    def __init__(self, bus: Bus):
        self.lock = threading.Lock()
        self.rows: list[tuple[float, dict[str, str]]] = []
        bus.subscribe(topics.DIAGNOSTICS, self._on)

    def _on(self, d: Any) -> None:
        for s in d.status:
            if s.name == "sim":
                with self.lock:
                    self.rows.append((time.monotonic(), {"message": s.message} | {kv.key: kv.value for kv in s.values}))

    def after(self, t: float) -> list[dict[str, str]]:
        with self.lock:
            return [v for at, v in self.rows if at > t]


@pytest.fixture(scope="module")
def secure_sim(tmp_path_factory: pytest.TempPathFactory, cert_dir: Path) -> Iterator[tuple[config_mod.Config, Path]]:
    """A secure router and a lockstep sim as real processes, no controller: simulated time stands
    still until a command for the sim's state arrives."""
    d = tmp_path_factory.mktemp("secure_sim")
    path = secure_variant(d, cert_dir)
    router = Service("router", path, d)
    sim = None
    try:
        router.wait_output("router listening on tls/", WAIT_S)
        sim = Service("sim", path, d)
        sim.wait_output(" ready: ", WAIT_S)
        yield config_mod.load(path), d
    finally:
        for s in (sim, router):
            if s is not None:
                s.kill()


# --- (a) no certificate, no connection -------------------------------------------------------------

@pytest.mark.processes
def test_a_session_without_a_valid_client_certificate_cannot_connect(secure_sim, cert_dir, tmp_path):
    cfg, _ = secure_sim
    endpoint = cfg.bus.connect[0]
    ca = str(cert_dir / "ca.pem")
    # as a client: the router demands a certificate in the handshake, so opening fails at once
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(raw_session_config("client", endpoint, {"root_ca_certificate": ca}))
    # plain TCP on the TLS port: no Zenoh session either
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(raw_session_config("client", endpoint.replace("tls/", "tcp/"), {}))
    # a well-formed certificate named "controller", signed by another CA: refused as well
    other = tmp_path / "other_ca"
    certs_mod.generate(other, ("controller",))
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(raw_session_config("client", endpoint, {
            "root_ca_certificate": ca, "connect_certificate": str(other / "controller.pem"),
            "connect_private_key": str(other / "controller.key"), "enable_mtls": True}))
    # as a peer the session opens (a peer keeps trying in the background) but is never admitted:
    # no router, no liveliness token, no sample within QUIET_S, while a certified session opened at
    # the same time hears the sim within the same bound
    heard: list[str] = []
    with zenoh.open(raw_session_config("peer", endpoint, {"root_ca_certificate": ca})) as outsider, \
            Bus(cfg.bus, "probe", identity=security.STRANGER) as insider:
        outsider.declare_subscriber(f"{cfg.bus.domain_id}/**", lambda s: heard.append(str(s.key_expr)))
        states = insider.latest(topics.JOINT_STATES)
        wait_until(lambda: "sim" in insider.alive_services() and states.count > 0, WAIT_S, "the sim, seen by a certified session")
        t_end = time.monotonic() + QUIET_S
        while time.monotonic() < t_end:
            tokens = [str(r.ok.key_expr) for r in outsider.liveliness().get(f"@ros2_lv/{cfg.bus.domain_id}/**", timeout=0.3)
                      if r.ok is not None]
            assert tokens == [], f"an uncertified peer saw liveliness tokens {tokens}"
        assert list(outsider.info.routers_zid()) == [] and list(outsider.info.peers_zid()) == []
        assert heard == [], f"an uncertified peer heard {heard[:5]}"


def key(cfg: BusConfig, topic: topics.Topic, namespace: str | None = None) -> str:
    """A topic's data key, as a ROS 2 node on rmw_zenoh would write it."""
    ns = cfg.namespace if namespace is None else namespace
    return rmw.data_key(cfg.domain_id, f"{ns}/{topic.key}", topic.type_name, topic.type_hash)


# --- (b) a certified session without the right: its commands never reach the sim -------------------

def command_for(js: JointState) -> JointCommand:
    """A well-formed command answering state `js`: exactly what would step a lockstep sim."""
    n = len(js.name)
    return JointCommand(Header(js.header.stamp), JointCommand.MODE_EFFORT, list(js.name), np.zeros(n), np.zeros(n),
                        np.zeros(n))


@pytest.mark.processes
def test_commands_from_identities_other_than_the_controller_never_reach_the_sim(secure_sim):
    cfg, _ = secure_sim
    with Bus(cfg.bus, "watcher", identity="recorder") as watcher, \
            Bus(cfg.bus, "intruder-tools", identity=security.TOOLS) as tools, \
            Bus(cfg.bus, "intruder-stranger", identity=security.STRANGER) as stranger:
        diag = SimDiag(watcher)
        states = watcher.latest(topics.JOINT_STATES)
        js = watcher.wait_for(states, "the sim's joint states", WAIT_S)
        baseline = wait_until(lambda: diag.after(0), WAIT_S, "the sim's diagnostics")[-1]
        cmd = command_for(js)
        pubs = [tools.publisher(topics.COMMAND), stranger.publisher(topics.COMMAND)]
        # the route exists (the sim's subscriber is declared to them), so what follows is the ACL
        wait_until(lambda: all(p.matched() for p in pubs), WAIT_S, "the intruders' publishers to match the sim")
        for p in pubs:
            for _ in range(200):
                p.put(cmd)
        t_sent = time.monotonic()
        later = wait_until(lambda: diag.after(t_sent)[1:], WAIT_S, "two sim diagnostics after the intruders' commands")
        print("sim before:", {k: baseline[k] for k in ("steps", "commands_received", "commands_rejected")},
              "after 400 intruder commands:", {k: later[-1][k] for k in ("steps", "commands_received", "commands_rejected")})
        for k in ("steps", "commands_received", "commands_rejected", "messages_dropped"):
            assert later[-1][k] == baseline[k], f"sim {k} moved from {baseline[k]} to {later[-1][k]}: {later[-1]}"
        assert later[-1]["sim_time_s"] == baseline["sim_time_s"]
        # the same command under the controller's certificate arrives and steps the sim
        with Bus(cfg.bus, "controller-identity", identity="controller") as ctl:
            pub = ctl.publisher(topics.COMMAND)
            wait_until(lambda: pub.matched(), WAIT_S, "the controller's publisher to match the sim")
            t_ok = time.monotonic()
            js_now = states.value
            pub.put(command_for(js_now))
            after = wait_until(lambda: [d for d in diag.after(t_ok) if int(d["commands_received"]) > int(baseline["commands_received"])],
                               WAIT_S, "the controller identity's command to reach the sim")
            assert int(after[-1]["steps"]) > int(baseline["steps"]), after[-1]


# --- the whole table, on a router in this process ----------------------------------------------------

@pytest.fixture
def acl_router(cert_dir) -> Iterator[BusConfig]:
    port = free_port()
    cfg = BusConfig(**{k: v for k, v in secure_bus(cert_dir, port).items() if k != "tls"}, namespace=f"/acl{port}",
                    wait_timeout_s=WAIT_S, tls=TlsConfig(True, str(cert_dir / "ca.pem"), str(cert_dir), True))
    with zenoh.open(zenoh_config(cfg, router=True)):
        yield cfg


@pytest.mark.processes
def test_each_identity_puts_only_on_its_own_topics(acl_router):
    cfg = acl_router
    every = topics.ALL + topics.WALL + topics.ROS + topics.MOBILE
    heard: set[tuple[str, str]] = set()
    lock = threading.Lock()

    def on_sample(s: zenoh.Sample) -> None:
        with lock:
            heard.add((s.payload.to_bytes().decode(), rmw.relative_name(cfg.namespace, str(s.key_expr)) or str(s.key_expr)))

    senders = [i for i in security.IDENTITIES if i != "router"]
    outside: list[str] = []
    with zenoh.open(zenoh_config(cfg, identity="recorder")) as listener:
        listener.declare_subscriber(f"{cfg.domain_id}/{cfg.namespace[1:]}/**", on_sample)
        listener.declare_subscriber(f"{cfg.domain_id}/x{cfg.namespace[1:]}/**", lambda s: outside.append(str(s.key_expr)))
        sessions = {i: zenoh.open(zenoh_config(cfg, identity=i)) for i in senders}
        try:
            for identity, s in sessions.items():
                # forbidden first: had any been let through, it would come before the allowed ones
                cmd = topics.COMMAND
                s.put(key(cfg, cmd, f"/x{cfg.namespace[1:]}"), identity.encode())   # outside the namespace
                # the command's name with another type's hash: a different key, refused for everyone
                s.put(key(cfg, cmd).rsplit("/", 1)[0] + "/" + topics.ESTOP.type_hash, identity.encode())
                for t in sorted(every, key=lambda t: t in security.PUBLISH[identity]):
                    s.put(key(cfg, t), identity.encode())
            expected = {(i, t.key) for i in senders for t in security.PUBLISH[i]}
            wait_until(lambda: expected <= heard, WAIT_S, f"the allowed puts ({len(expected)})")
            t_end = time.monotonic() + 0.3
            while time.monotonic() < t_end:   # a bounded look for stragglers
                time.sleep(0.02)
        finally:
            for s in sessions.values():
                s.close()
    with lock:
        assert heard == expected, f"let through: {sorted(heard - expected)}; held back: {sorted(expected - heard)}"
    assert ("controller", topics.COMMAND.key) in heard and ("planner", topics.TRAJECTORY.key) in heard
    assert not [h for h in heard if h[0] == security.STRANGER]
    assert outside == [], f"puts outside the namespace passed: {outside}"


@pytest.mark.processes
@pytest.mark.parametrize("action, server, callers", [
    (nodes.FOLLOW_JOINT_TRAJECTORY, "controller", {"planner"}),
    (nodes.MOVE, "planner", {security.TOOLS}),
    (nodes.BUILD_WALL, "planner", {security.TOOLS}),
], ids=["follow_joint_trajectory", "move", "build_wall"])
def test_an_actions_goals_come_only_from_its_clients_and_reach_only_its_server(acl_router, action, server, callers):
    """An action's send_goal service: only the table's clients' queries reach the server's
    queryable (the planner's for the controller's FollowJointTrajectory, the tools' for the
    planner's Move and BuildWall); a queryable another identity declares on the same key is never asked."""
    cfg = acl_router
    key = rmw.data_key(cfg.domain_id, f"{cfg.namespace}/{action.send_goal.key}", action.send_goal.type_name,
                       action.send_goal.type_hash)
    asked: list[tuple[str, str]] = []

    def serve(who: str) -> Any:
        def on_query(q: zenoh.Query) -> None:
            asked.append((who, q.payload.to_bytes().decode() if q.payload is not None else ""))
            q.reply(key, who.encode())
        return on_query

    names = ("controller", "planner", security.TOOLS, security.STRANGER)
    sessions = {i: zenoh.open(zenoh_config(cfg, identity=i)) for i in names}
    # a second session poses as the server (in the caller's own session a queryable would answer
    # without the router ever seeing the query)
    sessions["fake server"] = zenoh.open(zenoh_config(cfg, identity=security.STRANGER))
    probe = next(iter(callers))
    try:
        qs = [sessions[server].declare_queryable(key, serve(server), complete=True),
              sessions["fake server"].declare_queryable(key, serve("stranger"), complete=True)]
        wait_until(lambda: [r for r in sessions[probe].get(key, payload=b"probe", timeout=1.0) if r.ok is not None],
                   WAIT_S, f"the {server}'s queryable to reach the {probe}")
        asked.clear()
        answered = {}
        for caller in (n for n in names if n != server):
            replies = list(sessions[caller].get(key, payload=caller.encode(), timeout=1.5,
                                                target=zenoh.QueryTarget.ALL))
            answered[caller] = [r.ok.payload.to_bytes() for r in replies if r.ok is not None]
        assert answered == {c: [server.encode()] if c in callers else [] for c in names if c != server}, answered
        assert sorted(asked) == sorted((server, c) for c in callers), asked
        del qs
    finally:
        for sess in sessions.values():
            sess.close()


@pytest.mark.processes
def test_no_identity_can_declare_another_services_token(acl_router):
    cfg = acl_router
    with zenoh.open(zenoh_config(cfg, identity="sim")) as sim, \
            zenoh.open(zenoh_config(cfg, identity=security.STRANGER)) as stranger, \
            zenoh.open(zenoh_config(cfg, identity=security.TOOLS)) as tools:
        seen: set[str] = set()
        graph = f"@ros2_lv/{cfg.domain_id}/**"
        sim.liveliness().declare_subscriber(graph, lambda s: seen.add(rmw.parse_token(str(s.key_expr)).node), history=True)

        def node(session: zenoh.Session, name: str, kind: str = rmw.NODE) -> str:
            extra = {} if kind == rmw.NODE else dict(name=f"{cfg.namespace}/planner/trajectory", qos=rmw.DEFAULT_QOS,
                                                     type_name=topics.TRAJECTORY.type_name,
                                                     type_hash=topics.TRAJECTORY.type_hash)
            return rmw.Entity(cfg.domain_id, str(session.info.zid()), 0, 0 if kind == rmw.NODE else 1, kind,
                              cfg.namespace, name, **extra).token()

        keep = [stranger.liveliness().declare_token(node(stranger, "controller")),
                tools.liveliness().declare_token(node(tools, "planner")),
                tools.liveliness().declare_token(node(tools, "planner", rmw.PUBLISHER)),   # a forged publisher
                stranger.liveliness().declare_token(node(stranger, "stranger")),
                tools.liveliness().declare_token(node(tools, "goal"))]
        wait_until(lambda: {"stranger", "goal"} <= seen, WAIT_S, "the honest tokens")
        got = {rmw.parse_token(str(r.ok.key_expr)).node for r in sim.liveliness().get(graph, timeout=1.0)
               if r.ok is not None}
        assert seen == {"stranger", "goal"} and got == {"stranger", "goal"}, (seen, got)
        del keep


# --- (c) the secure launch runs the motion demo end to end ------------------------------------------

@pytest.mark.processes
@pytest.mark.timeout(240)
def test_the_secure_launch_runs_the_motion_demo_and_records_it_all(tmp_path, cert_dir):
    path = secure_variant(tmp_path, cert_dir, {"planner": {"sequences": {"short": ["above_pick", "home"]}}})
    launcher = Launcher(path, echo=False)
    assert launcher.cfg.bus.connect[0].startswith("tls/") and launcher.cfg.bus.mode == "client"
    goal = MoveGoal(named_sequence="short")
    run = run_goal(launcher, "demo", lambda bus: send_goal(bus, goal, timeout_s=120.0))
    assert run.failed() is None, run.failed()
    assert run.result.state == MotionStatus.SUCCEEDED, run.result.message
    assert all(c == 0 for c in run.exit_codes.values()), run.exit_codes
    router_log = "\n".join(launcher.procs["router"].lines)
    assert "TLS, mutual authentication, access control on" in router_log, router_log
    steps = int(re.search(r"after (\d+) steps", "\n".join(launcher.procs["sim"].lines)).group(1))
    info = summarize(run.recording)
    counts = {k.lstrip("/"): v["count"] for k, v in info["topics"].items()}
    print(f"secure demo: {steps} steps in {run.wall_s:.1f} s of wall time; recorded {info['message_count']} messages", counts)
    assert info["gaps"] == [], info["gaps"]
    for t in topics.ALL:
        if t is not topics.ESTOP:   # nobody engaged it
            assert counts.get(t.key, 0) > 0, f"{t.key} missing from the recording: {counts}"
    # lockstep: every step was one command answering one state, and the recorder has each of them
    assert steps > 500 and counts[topics.COMMAND.key] >= steps and counts[topics.JOINT_STATES.key] >= steps, (steps, counts)


# --- the default stays zero-config and on loopback ---------------------------------------------------

def own_listening_sockets() -> list[tuple[str, str]]:
    """(protocol, local address) of every socket of this process bound for listening or receiving."""
    inodes = set()
    for fd in Path("/proc/self/fd").iterdir():
        try:
            m = re.fullmatch(r"socket:\[(\d+)\]", str(fd.readlink()))
        except OSError:
            continue
        if m:
            inodes.add(m.group(1))
    out = []
    for proto, listen_state in (("tcp", "0A"), ("tcp6", "0A"), ("udp", "07"), ("udp6", "07")):
        for line in Path(f"/proc/net/{proto}").read_text().splitlines()[1:]:
            f = line.split()
            if f[9] in inodes and f[3] == listen_state:
                out.append((proto, f[1]))
    return out


def address(proto: str, hex_addr: str) -> str:
    host, port = hex_addr.split(":")
    raw = bytes.fromhex(host)
    if proto.endswith("6"):
        words = [raw[i:i + 4][::-1] for i in range(0, 16, 4)]
        return f"[{ipaddress.IPv6Address(b''.join(words))}]:{int(port, 16)}"
    return f"{'.'.join(str(b) for b in raw[::-1])}:{int(port, 16)}"


def test_the_default_local_mode_is_zero_config_and_listens_on_loopback_only():
    for launch_file in (DEFAULT_CONFIG, ROOT / "shared/config/bricklaying.toml"):
        bus = config_mod.load(launch_file).bus
        assert not bus.tls.enabled and bus.mode == "peer" and not bus.multicast_scouting, launch_file
        assert all(e.startswith("tcp/127.0.0.1:") for e in bus.connect + bus.router_listen + bus.listen), bus
    # a router and a peer as the defaults make them, moved to a free port so no running demo is disturbed
    defaults = BusConfig()
    assert defaults.listen == ["tcp/127.0.0.1:0"] and defaults.router_listen == ["tcp/127.0.0.1:7447"]
    port = free_port()
    cfg = BusConfig(connect=[f"tcp/127.0.0.1:{port}"], router_listen=[f"tcp/127.0.0.1:{port}"], namespace=f"/lo{port}")
    before = set(own_listening_sockets())
    with zenoh.open(zenoh_config(cfg, router=True)), Bus(cfg, "probe") as bus:
        assert bus.identity == security.TOOLS
        opened = [address(p, a) for p, a in set(own_listening_sockets()) - before]
    print("listening:", opened)
    assert f"127.0.0.1:{port}" in opened, opened
    assert opened and all(a.startswith("127.0.0.1:") for a in opened), f"not on loopback: {opened}"


# --- configuration and certificates -----------------------------------------------------------------

def load_with_bus(tmp_path: Path, bus: dict[str, Any]) -> config_mod.Config:
    return config_mod.load(write_variant(tmp_path, {"bus": bus}, "bad.toml"))


@pytest.mark.processes
def test_secure_settings_are_checked_on_load_with_the_file_and_key_named(tmp_path, cert_dir):
    port = free_port()
    ok = secure_bus(cert_dir, port)
    assert load_with_bus(tmp_path, ok).bus.tls.enabled
    cases = [
        (ok | {"mode": "peer"}, "bus.tls.enabled needs bus.mode = 'client'"),
        (ok | {"connect": [f"tcp/127.0.0.1:{port}"]}, f"bus.connect endpoint 'tcp/127.0.0.1:{port}' must be tls/"),
        (ok | {"router_listen": [f"tcp/127.0.0.1:{port}"]}, "bus.router_listen endpoint"),
        ({"connect": [f"tls/127.0.0.1:{port}"]}, "is TLS but bus.tls.enabled is false"),
        (ok | {"tls": ok["tls"] | {"ca": str(tmp_path / "nope.pem")}}, f"bus.tls.ca {tmp_path / 'nope.pem'} does not exist"),
        (ok | {"tls": ok["tls"] | {"certs": str(tmp_path / "nodir")}}, f"bus.tls.certs {tmp_path / 'nodir'} is not a directory"),
        (ok | {"tls": ok["tls"] | {"acl": "yes"}}, "bus.tls.acl must be a bool"),
        (ok | {"tls": ok["tls"] | {"password": "x"}}, "bus.tls: unknown key(s) ['password']"),
    ]
    for bus, needle in cases:
        with pytest.raises(ConfigError) as info:
            load_with_bus(tmp_path, bus)
        assert needle in str(info.value) and "bad.toml" in str(info.value), (bus, str(info.value))
    # a missing certificate is named when the session that needs it opens
    cfg = load_with_bus(tmp_path, ok).bus
    with pytest.raises(ConfigError, match=re.escape(f"certificate of identity 'nobody' {cert_dir / 'nobody.pem'} does not exist")):
        tls_files(cfg, "nobody")


def test_the_secure_launch_file_is_the_demo_on_tls_with_the_certificates_just_certs_writes(tmp_path):
    data = tomllib.loads(SECURE.read_text())
    demo = tomllib.loads(DEFAULT_CONFIG.read_text())
    assert data["bus"]["mode"] == "client" and data["bus"]["tls"]["enabled"] and data["bus"]["tls"]["acl"]
    assert ROOT / data["bus"]["tls"]["ca"] == certs_mod.DEFAULT_DIR / "ca.pem"
    assert ROOT / data["bus"]["tls"]["certs"] == certs_mod.DEFAULT_DIR
    assert all(e.startswith("tls/") for e in data["bus"]["connect"] + data["bus"]["router_listen"])
    same = {k: v for k, v in data.items() if k not in ("bus", "run")}
    assert same == {k: v for k, v in demo.items() if k not in ("bus", "run")}, \
        "secure.toml is demo.toml with a secure [bus]: carry changes to demo.toml over"
    assert "certs/" in (ROOT / ".gitignore").read_text().splitlines()
    # without the certificates it is refused with what to do (here: pointed at an empty directory)
    data["bus"]["tls"] |= {"ca": str(tmp_path / "ca.pem"), "certs": str(tmp_path)}
    (tmp_path / "nocerts.toml").write_bytes(tomli_w.dumps(data).encode())
    with pytest.raises(ConfigError, match=re.escape(f"bus.tls.ca {tmp_path / 'ca.pem'} does not exist; generate test "
                                                    "certificates with `just certs`")):
        config_mod.load(tmp_path / "nocerts.toml")


def openssl_text(pem: Path) -> str:
    return subprocess.run(["openssl", "x509", "-in", str(pem), "-noout", "-text"], capture_output=True, text=True,
                          check=True).stdout


@pytest.mark.processes
def test_certificates_have_what_rustls_and_the_acl_need(cert_dir):
    ca = openssl_text(cert_dir / "ca.pem")
    assert "CA:TRUE" in ca and "Certificate Sign" in ca
    for identity in security.IDENTITIES:
        pem = cert_dir / f"{identity}.pem"
        text = openssl_text(pem)
        assert f"Subject: CN = {identity}" in text, text
        assert "CA:FALSE" in text and "TLS Web Server Authentication, TLS Web Client Authentication" in text, identity
        assert "id-ecPublicKey" in text and "prime256v1" in text, identity
        assert (cert_dir / f"{identity}.key").stat().st_mode & 0o077 == 0, f"{identity}.key is readable by others"
        verify = subprocess.run(["openssl", "verify", "-CAfile", str(cert_dir / "ca.pem"), str(pem)], capture_output=True, text=True)
        assert verify.returncode == 0, verify.stdout + verify.stderr
    router = openssl_text(cert_dir / "router.pem")
    assert "DNS:router, DNS:localhost, IP Address:127.0.0.1" in router, router


def test_the_acl_table_gives_the_control_path_to_one_identity_each():
    bus = BusConfig()
    acl = security.acl(bus)
    assert acl["enabled"] and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    assert len(rules) == len(acl["rules"]), "rule ids must be unique"
    subjects = {s["id"] for s in acl["subjects"]}
    for p in acl["policies"]:
        assert set(p["rules"]) <= set(rules) and set(p["subjects"]) <= subjects, p

    def putters(key: str) -> set[str]:
        out = set()
        for p in acl["policies"]:
            for rid in p["rules"]:
                r = rules[rid]
                if r["permission"] == "allow" and "put" in r["messages"] and "ingress" in r["flows"] and key in r["key_exprs"]:
                    out |= {s.removeprefix("cn-") for s in p["subjects"]}
        return out

    assert putters(key(bus, topics.COMMAND)) == {"controller"}
    assert putters(key(bus, topics.TRAJECTORY)) == {"planner"}
    assert putters(key(bus, topics.JOINT_STATES)) == {"sim", "servo_bridge"}
    assert putters(key(bus, topics.ESTOP)) == {security.TOOLS}
    assert putters(key(bus, topics.GOAL)) == putters(key(bus, topics.WALL_GOAL)) == {"planner"}   # records
    assert not any(security.PUBLISH[i] for i in (security.STRANGER, "router"))
    # every topic someone publishes has a publisher in the table, and the row of a service's own
    # topics (topics.py `publisher`) includes that service
    for t in topics.ALL + topics.WALL + topics.MOBILE:
        assert putters(key(bus, t)), f"nobody may publish {t.key}"
        if t.publisher in security.SERVICES:
            assert t.publisher in putters(key(bus, t)), t.key
    assert security.identity_for("sim") == "sim" and security.identity_for("goal") == security.TOOLS
