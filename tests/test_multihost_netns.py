"""One run across hosts, on real separate network stacks: network namespaces A, B and C joined by
veth pairs (tests/_netns.py; root), the world in A, agents in B, an outsider in C.

Checked: the README's two commands run as written (plus an output folder and a step limit) and,
lockstep at loss 0, give the trajectories of a single-host run; loss p on the radio is p per
receiver across hosts, one decision per (message, receiver); killing host B's ``join`` is noticed
within 1 s and reported; a client in C without the run's certificate or credential cannot join.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _netns  # noqa: E402

REPO = _netns.REPO
PY = sys.executable
pytestmark = pytest.mark.slow

_WHY = _netns.why_not()
if _WHY:
    pytest.skip(f"no network-namespace hosts: {_WHY}", allow_module_level=True)


@pytest.fixture(scope="module")
def hosts():
    with _netns.Hosts(third=True) as h:
        yield h


def _wait(path: Path, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if path.exists():
            return True
        time.sleep(0.05)
    return False


def _readme_commands() -> tuple[list[str], list[str]]:
    """The README's launch (with --listen) and join commands, as argv."""
    text = (REPO / "README.md").read_text()
    launch = next(line for line in text.splitlines() if re.match(r"\.venv/bin/commgen-swarm launch .*--listen", line))
    join = next(line for line in text.splitlines() if line.startswith(".venv/bin/commgen-swarm join"))
    return shlex.split(launch.split("#")[0]), shlex.split(join.split("#")[0])


def _start(hosts, host: str, argv: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen(hosts.exec(host, argv), cwd=REPO, stdout=open(log, "w"), stderr=subprocess.STDOUT)


def _echo_launch(hosts, tmp: Path, n: int, remote: str, network: dict, runtime: dict) -> subprocess.Popen:
    argv = [PY, "tests/_netns.py", "launch", str(tmp / "a"), "--echo", str(n), "--remote", remote,
            "--listen", f"tls/{_netns.A_ADDR}:7447", "--network", json.dumps(network),
            "--runtime", json.dumps(runtime), "--timeout", "120"]
    return _start(hosts, "A", argv, tmp / "launch.log")


def _join(hosts, tmp: Path, agents: str) -> subprocess.Popen:
    jf = tmp / "a" / "join" / "host0.json"
    assert _wait(jf, 30), (tmp / "launch.log").read_text()
    argv = [PY, "-m", "commgen_swarm.cli", "join", f"tls/{_netns.A_ADDR}:7447", "--agents", agents,
            "--credentials", str(jf), "--out", str(tmp / "b"), "--timeout", "120"]
    return _start(hosts, "B", argv, tmp / "join.log")


def test_readme_commands_across_hosts_give_the_single_host_trajectories(hosts, tmp_path):
    launch, join = _readme_commands()
    assert "--remote-agents" in launch and join[2].startswith("tls/")
    extra = ["--max-steps", "30", "--no-record"]
    a = _start(hosts, "A", [str(REPO / launch[0]), *launch[1:], "--out", str(tmp_path / "a"), *extra],
               tmp_path / "launch.log")
    jf = tmp_path / "a" / "join" / Path(join[join.index("--credentials") + 1]).name
    assert _wait(jf, 60), (tmp_path / "launch.log").read_text()
    creds = join.index("--credentials") + 1
    b = _start(hosts, "B", [str(REPO / join[0]), *join[1:creds], str(jf), *join[creds + 1:],
                            "--out", str(tmp_path / "b")], tmp_path / "join.log")
    assert a.wait(240) in (0, 1), (tmp_path / "launch.log").read_text()
    assert b.wait(30) == 0, (tmp_path / "join.log").read_text()
    # the same scenario on one host (in A, loopback only)
    one = subprocess.run(hosts.exec("A", [str(REPO / launch[0]), "launch", launch[2], "--out", str(tmp_path / "one"),
                                          *extra, "--quiet"]), cwd=REPO, capture_output=True, text=True, timeout=240)
    assert one.returncode in (0, 1), one.stderr
    multi = np.load(tmp_path / "a" / "trajectory.npz")
    single = np.load(tmp_path / "one" / "trajectory.npz")
    assert multi["position"].shape == single["position"].shape
    np.testing.assert_allclose(multi["position"], single["position"], atol=1e-6)
    np.testing.assert_allclose(multi["action"], single["action"], atol=1e-6)
    outcome = json.loads((tmp_path / "a" / "outcome.json").read_text())
    remote = [int(i) for i in re.findall(r"\d+", launch[launch.index("--remote-agents") + 1])]
    assert all(outcome["hosts"][i].startswith("host0") for i in range(remote[0], remote[-1] + 1))
    assert outcome["delivered_fraction"] == 1.0 and outcome["late_actions"] == 0
    assert "host0" in (tmp_path / "launch.log").read_text()  # the table's host column


def test_loss_is_p_per_receiver_across_hosts(hosts, tmp_path):
    n, steps, p = 6, 80, 0.3
    a = _echo_launch(hosts, tmp_path, n, "3-5", {"loss": p}, {"mode": "lockstep", "max_steps": steps})
    b = _join(hosts, tmp_path, "3-5")
    assert a.wait(180) in (0, 1), (tmp_path / "launch.log").read_text()
    assert b.wait(30) == 0, (tmp_path / "join.log").read_text()
    outcome = json.loads((tmp_path / "a" / "outcome.json").read_text())
    links = {**json.loads((tmp_path / "a" / "rejects" / "relay_links.json").read_text()),
             **json.loads((tmp_path / "b" / "rejects" / "relay_links.json").read_text())}
    assert sorted(links, key=int) == [str(i) for i in range(n)]  # one relay decides for each receiver
    for i, c in links.items():
        # every peer's message of every tick met receiver i's loss decision exactly once
        assert c["down_sent"] == (n - 1) * steps, (i, c)
        assert c["down_dropped"] / c["down_sent"] == pytest.approx(p, abs=0.08), (i, c)
    # lockstep: what the agents heard is exactly what the two relays delivered
    assert outcome["heard"] == sum(c["down_delivered"] for c in links.values())
    assert outcome["delivered_fraction"] == pytest.approx(1 - p, abs=0.04)
    assert outcome["late_actions"] == 0


_ATTACKS = r"""
import json, sys, zenoh
from commgen_swarm.runtime.tls import RunCA, write_issued
from pathlib import Path
jf, here = json.loads(Path(sys.argv[1]).read_text()), Path(sys.argv[2])
here.mkdir(parents=True, exist_ok=True)
for name in ("ca", "cert", "key"):
    (here / f"{name}.pem").write_text(jf["tls"][name])
stranger = write_issued(here, "stranger", RunCA("someone-else").issue("host0"))
good = {"ca": str(here / "ca.pem"), "cert": str(here / "cert.pem"), "key": str(here / "key.pem")}
user = "agent" + str(jf["agents"][0])
cases = {
    "plain tcp": ("tcp", None, None),
    "tls, no client certificate": ("tls", {"root_ca_certificate": good["ca"]}, None),
    "tls, a certificate of another CA": ("tls", {"root_ca_certificate": good["ca"], "connect_certificate": stranger[0],
                                          "connect_private_key": stranger[1], "enable_mtls": True}, (user, jf["credentials"][user])),
    "the run's certificate, no credential": ("tls", {"root_ca_certificate": good["ca"], "connect_certificate": good["cert"],
                                             "connect_private_key": good["key"], "enable_mtls": True}, None),
    "the run's certificate, a wrong password": ("tls", {"root_ca_certificate": good["ca"], "connect_certificate": good["cert"],
                                                "connect_private_key": good["key"], "enable_mtls": True}, (user, "guess")),
}
out = {}
for name, (proto, tls, cred) in cases.items():
    for port in (7447, 7448):
        c = zenoh.Config()
        c.insert_json5("mode", '"client"')
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5("connect/endpoints", json.dumps([f"{proto}/10.0.0.1:{port}"]))
        c.insert_json5("connect/timeout_ms", "1500")
        for k, v in (tls or {}).items():
            c.insert_json5("transport/link/tls/" + k, json.dumps(v))
        if cred:
            c.insert_json5("transport/auth/usrpwd/user", json.dumps(cred[0]))
            c.insert_json5("transport/auth/usrpwd/password", json.dumps(cred[1]))
        try:
            s = zenoh.open(c)
            s.put(jf["spec"]["run_id"].join(["commgen/", "/world/end"]), b"forged")
            s.put("commgen/" + jf["spec"]["run_id"] + "/act/0", b"forged")
            out[f"{name} :{port}"] = "opened a session"
            s.close()
        except zenoh.ZError:
            out[f"{name} :{port}"] = "refused"
print(json.dumps(out))
"""


def test_join_loss_is_noticed_within_a_second_and_outsiders_are_refused(hosts, tmp_path):
    steps = 250
    a = _echo_launch(hosts, tmp_path, 4, "2-3", {}, {"mode": "realtime", "max_steps": steps})
    b = _join(hosts, tmp_path, "2-3")
    try:
        assert _wait(tmp_path / "a" / "started", 60), (tmp_path / "launch.log").read_text()
        time.sleep(1.0)
        assert b.poll() is None, (tmp_path / "join.log").read_text()
        t_kill = time.time()
        os.kill(b.pid, signal.SIGKILL)
        b.wait(10)
        # the run goes on with agents 0-1: an outsider in C tries both of host A's ports
        attacks = subprocess.run(hosts.exec("C", [PY, "-c", _ATTACKS, str(tmp_path / "a" / "join" / "host0.json"),
                                                  str(tmp_path / "c")]), cwd=REPO, capture_output=True, text=True,
                                 timeout=120)
        running = a.poll() is None
        assert attacks.returncode == 0, attacks.stderr[-2000:]
        refused = json.loads(attacks.stdout.strip().splitlines()[-1])
        assert len(refused) == 10 and set(refused.values()) == {"refused"}, refused
        assert running, "the run ended before the outsider's tries were over"
        assert a.wait(90) == 2, (tmp_path / "launch.log").read_text()
    finally:
        for proc in (a, b):
            if proc.poll() is None:
                proc.kill()
    log = (tmp_path / "launch.log").read_text()
    outcome = json.loads((tmp_path / "a" / "outcome.json").read_text())
    assert outcome["reason"] == "max_steps" and outcome["steps"] == steps  # the run went on without them
    for i in ("2", "3"):
        left = outcome["lost_agents"][i]["token_left_at"]
        assert 0 <= left - t_kill < 1.0, (i, left - t_kill)
        assert f"agent{i} on host0 lost" in log
    assert {f["name"] for f in outcome["failed_processes"]} == {"agent2", "agent3"}
    # the two left keep acting on time: a lost host costs at most the tick in which it went, and a
    # loaded machine a few more (4 of 500 seen at load 28); 2% of the remaining actions is the bound
    assert outcome["late_actions"] <= 0.02 * 2 * steps
