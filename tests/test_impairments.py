"""The impairment layer: seeded, reproducible fates; rates and distributions as configured;
E-AGC under loss; the same fates in the distributed runtime, in-process and in verify."""

from __future__ import annotations

import re
import subprocess
import sys

import numpy as np
import pytest
from conftest import payloads_by_channel
from scipy import stats

from eagc.inprocess import record_in_process
from recordings.mcapio import iter_messages
from recordings.report import load_run, run_summary
from recordings.verify import verify
from topology import load_case
from wire.impair import COMMUNICATION_KEYS, ImpairmentError, Link, parse_rules
from wire.protocol import decode

LOSS30 = {"keys": list(COMMUNICATION_KEYS), "loss": 0.3}


def channels(path):
    return payloads_by_channel(path)


def fates(path):
    return [decode(d) for k, d, *_ in iter_messages(path) if "/fate/" in k]


@pytest.fixture(scope="module")
def lossy(tmp_path_factory):
    d = tmp_path_factory.mktemp("lossy")
    path = d / "eagc.mcap"
    record_in_process(load_case("five_bus"), "eagc", path, 60.0, impairments=(LOSS30,), seed=3)
    return path


def test_eagc_with_30_percent_loss_on_every_intv_link_regulates(lossy):
    s = run_summary(load_run(lossy))
    assert all(abs(v) < 10e-3 for v in s["freq_dev_final_hz"].values())
    assert s["messages"]["complete"]


def test_observed_drop_rate_within_three_standard_errors(lossy):
    dropped = [f for f in fates(lossy) if f.val["dropped"] == 1.0]
    # every message the receivers took on an impaired link had a fate drawn
    offered = 0
    for key, data, *_ in iter_messages(lossy):
        rel = key.split("/", 2)[2]
        kind = rel.split("/")[2] if rel.count("/") >= 2 else ""
        if "/fate/" in key or kind not in ("zc", "zr", "us", "cmd", "tie"):
            continue
        k = decode(data).tick
        # what the receivers take (area period 5 ticks, system period 50, last tick 3000):
        # areas take tie on their ticks and every z_c; the coordinator z_r on system ticks;
        # commands are taken the tick after they are sent (none after the last tick)
        offered += {"tie": k % 5 == 0, "zc": True, "zr": k % 50 == 0,
                    "us": k < 3000, "cmd": k < 3000}[kind]
    rate = len(dropped) / offered
    se = np.sqrt(0.3 * 0.7 / offered)
    assert offered > 5000
    assert abs(rate - 0.3) < 3 * se


def test_same_seed_same_bytes_other_seed_other_drops(tmp_path, lossy):
    again = tmp_path / "again.mcap"
    other = tmp_path / "other.mcap"
    case = load_case("five_bus")
    record_in_process(case, "eagc", again, 60.0, impairments=(LOSS30,), seed=3)
    record_in_process(case, "eagc", other, 60.0, impairments=(LOSS30,), seed=4)
    a, b = channels(lossy), channels(again)
    assert set(a) == set(b) and all(a[k] == b[k] for k in a)
    drops = lambda p: {(f.sender, f.val["sent_tick"], f.val["seq"]) for f in fates(p)  # noqa: E731
                       if f.val["dropped"]}
    assert drops(lossy) != drops(other)


def test_distributed_lockstep_gives_the_same_fates(tmp_path):
    case = load_case("five_bus")
    res = subprocess.run([sys.executable, "-m", "eagc.cli", "run", "five_bus", "--duration", "6",
                          "--loss", "0.3", "--delay", "40ms", "--seed", "5", "--run-id", "imp",
                          "--out", str(tmp_path / "d"), "--quiet"], capture_output=True, text=True,
                         timeout=240)
    assert res.returncode == 0, res.stderr
    rule = {"keys": list(COMMUNICATION_KEYS), "delay_s": 0.04, "loss": 0.3}
    record_in_process(case, "eagc", tmp_path / "i.mcap", 6.0, run_id="imp", impairments=(rule,),
                      seed=5)
    a, b = channels(tmp_path / "d" / "run.mcap"), channels(tmp_path / "i.mcap")
    assert set(a) == set(b) and any("/fate/" in k for k in a)
    for k in a:
        assert a[k] == b[k], k
    for proc in ("gen/G1", "area/2", "coordinator", "plant"):  # re-execution with the fates
        assert verify(tmp_path / "d" / "run.mcap", proc).ok, proc


def _draw(rule: dict, n: int, seed: int = 11) -> list:
    (r,) = parse_rules([rule])
    link = Link(r, seed, "area/1", "gen/G1/zc", 0.02)
    return [link.fate(0.0) for _ in range(n)]


@pytest.mark.parametrize("delay,dist", [
    ({"kind": "uniform", "low": 0.01, "high": 0.09}, stats.uniform(0.01, 0.08)),
    ({"kind": "normal", "mean": 0.1, "std": 0.02}, stats.norm(0.1, 0.02)),
    ({"kind": "exponential", "mean": 0.05}, stats.expon(scale=0.05)),
])
def test_delay_distribution_matches_configuration(delay, dist):
    d = np.array([f.delay_s for f in _draw({"delay": delay}, 4000)])
    assert stats.kstest(d, dist.cdf).pvalue > 0.01
    assert stats.kstest(d + 0.01, dist.cdf).pvalue < 0.01  # and the test can fail


def test_bounded_delay_and_duplication():
    f = _draw({"delay": {"kind": "exponential", "mean": 0.05, "max": 0.06}, "duplicate": 0.2},
              4000)
    assert max(x.delay_s for x in f) <= 0.06
    dup = np.mean([x.copies == 2 for x in f])
    assert abs(dup - 0.2) < 3 * np.sqrt(0.2 * 0.8 / 4000)


def test_gilbert_elliott_bursts():
    f = _draw({"gilbert": {"p_good_bad": 0.05, "p_bad_good": 0.25}}, 20000)
    lost = np.array([x.dropped for x in f])
    # stationary loss = p_gb / (p_gb + p_bg); mean burst length = 1 / p_bg
    assert abs(lost.mean() - 0.05 / 0.30) < 0.02
    edges = np.flatnonzero(np.diff(np.concatenate([[0], lost.astype(int), [0]])))
    bursts = edges[1::2] - edges[::2]
    assert abs(bursts.mean() - 4.0) < 0.4


def test_outage_window_drops_everything_inside():
    (r,) = parse_rules([{"outages": [[1.0, 2.0]]}])
    link = Link(r, 1, "plant", "gen/G1/u", 0.02)
    got = [(t, link.fate(t).dropped) for t in np.arange(0, 3, 0.02)]
    assert all(d == (1.0 <= t < 2.0) for t, d in got)


@pytest.mark.parametrize("rule,msg", [
    ({"loss": 1.5}, "'loss' must be a number in [0, 1] (got 1.5)"),
    ({"delay": {"kind": "gamma"}}, "delay.kind must be one of"),
    ({"jitter": 1}, "unknown key 'jitter'"),
    ({"outages": [[2, 1]]}, "t_start < t_end"),
])
def test_bad_rules_named(rule, msg):
    with pytest.raises(ImpairmentError, match=re.escape(msg)):
        parse_rules([rule])


def test_cli_rejects_bad_impairment_options(tmp_path):
    res = subprocess.run([sys.executable, "-m", "eagc.cli", "simulate", "five_bus", "--loss", "2",
                          "--out", str(tmp_path / "x")], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and res.stderr.count("\n") == 1 and "--loss" in res.stderr


def test_sweep_writes_table_and_figure(tmp_path):
    res = subprocess.run([sys.executable, "-m", "eagc.cli", "sweep", "five_bus", "--delay", "0,100ms",
                          "--loss", "0,0.3", "--duration", "4", "--out", str(tmp_path), "--quiet"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "sweep.png").stat().st_size > 20_000
    assert res.stdout.count("| agc |") == 4 and res.stdout.count("| eagc |") == 4
