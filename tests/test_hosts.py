"""Agent hosts: many agents in one process, placed by a deployment file or ``--hosts``.

Real processes over real Zenoh sessions on loopback; the recordings are compared with the
in-process ones byte for byte (the placement of agents must not show in a recording).
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from eagc.deployment import DeploymentError, from_flag, parse
from eagc.inprocess import record_in_process
from recordings.mcapio import iter_messages
from tests.conftest import payloads_by_channel
from tests.test_distributed import _Lines
from tests.test_faults import scenario
from topology import load_case

EAGC = [sys.executable, "-m", "eagc.cli"]


def _run(*args, timeout=300):
    return subprocess.run([*EAGC, "run", *args], capture_output=True, text=True,
                          timeout=timeout)


def _by_channel(path: Path) -> dict[str, list[bytes]]:
    run_id = next(iter(iter_messages(path)))[0].split("/")[1]
    return {k.replace(run_id, "RUN", 1): v for k, v in payloads_by_channel(path).items()}


def _senders(path: Path) -> set[str]:
    from wire.protocol import decode

    return {decode(d).sender for _, d, *_ in iter_messages(path)}


# --- the deployment file ----------------------------------------------------------

FIVE = load_case("five_bus")


def test_a_deployment_maps_agents_to_hosts_and_the_rest_stays_alone():
    d = parse({"host": [{"name": "east", "areas": ["1"], "agents": ["coordinator"]},
                        {"name": "west", "agents": ["gen/G4"]}]}, FIVE)
    assert d.hosts == {"host/east": ["area/1", "gen/G1", "gen/G2", "coordinator"],
                       "host/west": ["gen/G4"]}
    order = ["recorder", "coordinator", "area/1", "area/2", "gen/G1", "gen/G2", "gen/G4",
             "gen/G5", "plant"]
    assert d.processes(order) == ["recorder", "host/east", "area/2", "host/west", "gen/G5",
                                  "plant"]
    per_area = from_flag("per-area", FIVE)
    assert sorted(per_area.host_of()) == ["area/1", "area/2", "gen/G1", "gen/G2", "gen/G4",
                                          "gen/G5"]
    assert len(from_flag("all", FIVE).host_of()) == 7
    assert list(from_flag("3", FIVE).hosts.values()) == [["gen/G1", "gen/G2", "gen/G4"],
                                                         ["gen/G5"]]


def test_sites_place_every_process_and_default_to_the_first():
    d = parse({"site": [{"name": "ctl", "router": "tcp/10.1.0.1:7447", "namespace": "ns-ctl",
                         "processes": ["plant", "recorder"]},
                        {"name": "east", "router": "tcp/10.1.0.2:7447"}],
               "host": [{"name": "a1", "areas": ["1"], "site": "east"}]}, FIVE)
    assert d.endpoint_of("host/a1", "x") == "tcp/10.1.0.2:7447"
    assert d.endpoint_of("plant", "x") == d.endpoint_of("area/2", "x") == "tcp/10.1.0.1:7447"
    assert d.site("plant").namespace == "ns-ctl" and d.site("host/a1").namespace is None


@pytest.mark.parametrize("raw,expect", [
    ({"hosts": []}, "unknown key 'hosts'"),
    ({"host": [{"name": "a", "agents": ["gen/G9"]}]}, "'gen/G9' names no agent"),
    ({"host": [{"name": "a", "agents": ["plant"]}]}, "plant cannot be hosted"),
    ({"host": [{"name": "a", "areas": ["7"]}]}, "no area '7'"),
    ({"host": [{"name": "a", "areas": ["1"]}, {"name": "b", "agents": ["gen/G1"]}]},
     "gen/G1 is hosted by host/a too"),
    ({"host": [{"name": "a"}]}, "hosts no agent"),
    ({"host": [{"name": "a b", "areas": ["1"]}]}, "needs a name"),
    ({"host": [{"name": "a", "areas": ["1"], "site": "x"}]}, "no site 'x'"),
    ({"host": [{"name": "a", "areas": ["1"], "cores": 2}]}, "unknown key 'cores'"),
    ({"site": [{"name": "s", "router": "10.0.0.1"}]}, "'router' must look like tcp/HOST:PORT"),
    ({"site": [{"name": "s", "router": "tcp/h:1"}, {"name": "s", "router": "tcp/h:2"}]},
     "named twice"),
    ({"site": [{"name": "s", "router": "tcp/h:1", "processes": ["gen/G1"]}],
      "host": [{"name": "a", "agents": ["gen/G1"]}]}, "gen/G1 is on host/a"),
    ({"site": 5}, "'site' must be an array of tables"),
    ({"host": "a"}, "'host' must be an array of tables"),
    ({"host": [{"name": "a", "areas": ["1"]}, {"name": "a", "areas": ["2"]}]}, "named twice"),
])
def test_bad_deployments_are_named_in_one_line(raw, expect):
    with pytest.raises(DeploymentError, match=re.escape(expect)) as err:
        parse(raw, FIVE, "dep.toml")
    assert "\n" not in str(err.value) and str(err.value).startswith("dep.toml")


def test_a_bad_deployment_file_is_exit_code_2(tmp_path):
    bad = tmp_path / "dep.toml"
    bad.write_text('[[host]]\nname = "a"\nagents = ["gen/G42"]\n')
    res = _run("five_bus", "--duration", "2", "--deployment", str(bad), "--out",
               str(tmp_path / "o"))
    assert res.returncode == 2 and "gen/G42" in res.stderr and "Traceback" not in res.stderr
    res = _run("five_bus", "--duration", "2", "--hosts", "zero", "--out", str(tmp_path / "o"))
    assert res.returncode == 2 and "--hosts must be" in res.stderr


# --- hosted runs -----------------------------------------------------------------------

def test_hosted_agents_with_faults_record_what_one_process_per_agent_records(tmp_path):
    """G1 (on a host with G2 and the coordinator) killed and restarted, area 2 (on a host
    with its generators) killed and restarted, the coordinator killed for good: each ends
    alone, its host carries on and restarts it, and the lock-step recording equals the
    in-process one on every channel byte for byte, with the same senders."""
    sc = scenario(tmp_path, [{"process": "gen/G1", "kill_at": 6.0, "restart_at": 12.0},
                             {"process": "area/2", "kill_at": 8.0, "restart_at": 14.0},
                             {"process": "coordinator", "kill_at": 9.0}], duration=20.0)
    dep = tmp_path / "dep.toml"
    dep.write_text('[[host]]\nname = "one"\nagents = ["gen/G1", "gen/G2", "coordinator"]\n'
                   '\n[[host]]\nname = "two"\nareas = ["2"]\n')
    out = tmp_path / "dist"
    res = _run("five_bus", "--control", "eagc", "--scenario", sc, "--deployment", str(dep),
               "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert "started host/one" in res.stderr and "started gen/G1" not in res.stderr
    assert "Traceback" not in res.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["messages"]["complete"] and summary["messages"]["lost"] == 0
    ref = tmp_path / "inproc.mcap"
    record_in_process(load_case("five_bus", sc), "eagc", ref, scenario=sc)
    got, want = _by_channel(out / "run.mcap"), _by_channel(ref)
    assert sorted(got) == sorted(want)
    for k in want:
        assert got[k] == want[k], k
    assert _senders(out / "run.mcap") == _senders(ref)


def test_a_host_banks_its_generator_agents_only_where_none_differs(tmp_path):
    """In lock-step a host runs its generator agents as one bank (agents.host_bank), except
    one with a fault of its own; none in real time or with an impairment rule. The other
    agents keep a shell each."""
    from dataclasses import replace

    from agents.host import build_host_work
    from wire.process import run_case
    from wire.runconf import RunConfig

    hosts = {"host/a": ["gen/G1", "gen/G2", "area/1"],
             "host/b": ["gen/G4", "gen/G5", "area/2", "coordinator"]}

    def work(**change):
        conf = replace(RunConfig("five_bus", "eagc", "r1", "tcp/127.0.0.1:1"), **change)
        w = build_host_work(conf, run_case(conf), hosts)
        return {h: (w[h].bank.names if w[h].bank else (), tuple(a.name for a in w[h].agents))
                for h in hosts}

    assert work() == {"host/a": (("gen/G1", "gen/G2"), ("area/1",)),
                      "host/b": (("gen/G4", "gen/G5"), ("area/2", "coordinator"))}
    faulted = scenario(tmp_path, [{"process": "gen/G1", "kill_at": 6.0, "restart_at": 12.0}])
    assert work(scenario=faulted)["host/a"] == (("gen/G2",), ("gen/G1", "area/1"))
    for change in ({"clock": "realtime"}, {"impairments": ({"keys": ["u"], "loss": 0.1},)}):
        assert all(bank == () for bank, _ in work(**change).values()), change


def test_killing_a_host_is_the_loss_of_every_agent_on_it(tmp_path):
    proc = subprocess.Popen([*EAGC, "run", "five_bus", "--clock", "realtime", "--duration",
                             "60", "--hosts", "per-area", "--out", str(tmp_path)],
                            stderr=subprocess.PIPE, text=True)
    try:
        out = _Lines(proc)
        pid = int(out.wait_for(r"started host/area1 \(pid (\d+)\)", 60).group(1))
        out.wait_for(r"run five_bus eagc realtime:\s+[1-9]", 60)
        os.kill(pid, signal.SIGKILL)
        for agent in ("area/1", "gen/G1", "gen/G2"):
            out.wait_for(rf"eagc run: lost {agent} on host/area1", 10)
        out.wait_for(r"process host/area1 died at t = [\d.]+ s simulated \(exit code -9", 10)
        assert proc.wait(30) == 1
    finally:
        if proc.poll() is None:
            proc.kill()
    text = "\n".join(line for _, line in out.lines)
    assert "Traceback" not in text and "lost gen/G4" not in text


def test_a_liveliness_query_answers_in_a_run_of_hundreds_of_processes():
    """ACTIVSg2000 has 441 agents. With Zenoh's default reply channel (256) a query then
    never returned (the plant hung in its announce). Now it returns, and what the runtime
    asks is answered: a process's own name (announce's identity check asks for that key
    alone) and a name known to be live (a host's settle). A wildcard answer may hold only
    part of the tokens (measured with 500: 149-500 of them, the same part several times in a
    row), so no code path needs a complete wildcard answer; it must hold no name that is not
    live."""
    import threading

    from wire.transport import Node, free_tcp_endpoint, open_router

    endpoint = free_tcp_endpoint()
    router = open_router(endpoint)
    try:
        with Node(endpoint, "many", "holder") as holder, Node(endpoint, "many", "asker") as asker:
            seen = asker.watch_liveliness("eagc/many/alive/**")
            names = [f"gen/G{i}" for i in range(500)]
            tokens = [holder.session.liveliness().declare_token(f"eagc/many/alive/{n}")
                      for n in names]
            for _ in range(500):  # every token has reached the asker's session
                seen.get(timeout=20.0)
            got: list[list[str]] = []
            t = threading.Thread(
                target=lambda: got.append(asker.live("eagc/many/alive/**", proof="gen/G499")),
                daemon=True)
            t.start()
            t.join(20.0)
            assert got, "the liveliness query did not return"
            assert "gen/G499" in got[0] and set(got[0]) <= set(names)
            for name in names[::25]:
                assert asker.live(f"eagc/many/alive/{name}") == [name]
            assert asker.live("eagc/many/alive/gen/G500") == []
            for tok in tokens:
                tok.undeclare()
    finally:
        router.close()
