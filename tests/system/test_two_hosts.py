"""Two hosts: env_node on one "machine" and t_learner on another, with discovery that
crosses between them, and the learner's policy converges (as in test_end_to_end.py: n = 4,
seed 1, the same bound).

Each machine is a network namespace made here, joined to the other by a veth pair with a
private /30 and nothing else: no default route, no bridge, so traffic goes only between the
two. That works from inside this suite's loopback-only namespace too: `ip netns add` makes
a fresh namespace whichever one it runs in. Discovery, both ways docs/across_machines.md
tells:
    subnet:        ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET, multicast over the veth (a
                   multicast route stands in for a real machine's default route);
    static_peers:  LOCALHOST plus ROS_STATIC_PEERS=<the other side's address>.
(OFF with static peers finds nothing: OFF turns discovery off altogether.)

This process is in neither namespace: a small rclpy probe in the learner's namespace waits
for policy_converged "true" and prints the report. That the loop really ran over the veth:
each node runs in its own namespace, and the veth's byte counters grew by more than the
lock-step messages of every step (discovery alone is a few kilobytes). Seconds to converge
from process start on the 2-core development machine, both modes alike: about 4, 5 to 15
while other test runs shared its cores (once 37, under the same 45 s bound as end to end).
"""

from __future__ import annotations

import itertools
import json
import os
import re
import shutil
import subprocess
import sys
import time

import pytest
from tlearn_ros import processes

#: Waits for the first policy_converged "true" on episode_stats (the learner's own QoS, so
#: the reports kept from before it matched come too), prints it as JSON and exits 0; exits
#: 1 after the seconds given.
PROBE = r"""
import json, sys, time
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from tlearn_msgs.msg import EpisodeStats
from tlearn_ros import qos

context = Context()
rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
node = rclpy.create_node("two_hosts_probe", context=context)
executor = SingleThreadedExecutor(context=context)
executor.add_node(node)
seen = []
node.create_subscription(EpisodeStats, "episode_stats", seen.append, qos.STATS_QOS)
deadline = time.monotonic() + float(sys.argv[1])
while time.monotonic() < deadline:
    executor.spin_once(timeout_sec=0.1)
    done = [m for m in seen if m.policy_converged == EpisodeStats.CONVERGED]
    if done:
        m = done[0]
        print(json.dumps({"agent": m.agent, "episode": m.episode, "final_state": m.final_state,
                          "total_steps": m.total_steps}), flush=True)
        sys.exit(0)
print(f"no policy_converged true in {len(seen)} reports", flush=True)
sys.exit(1)
"""

BOUND = 45.0  #: seconds to converge, as in test_end_to_end.py
NAME = re.compile(r"tlearn-(?P<pid>\d+)-\d+-[ab]")  #: this test's namespaces
_pairs = itertools.count()


def ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=15)


class Host:
    """One network namespace with its end of the veth."""

    def __init__(self, netns: str, dev: str, address: str):
        self.netns, self.dev, self.address = netns, dev, address

    def exec_argv(self, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.netns, *argv]

    def counters(self) -> dict:
        """The veth end's byte counters: {"rx": ..., "tx": ...}."""
        out = ip("-n", self.netns, "-s", "-j", "link", "show", self.dev)
        assert out.returncode == 0, out.stderr
        stats = json.loads(out.stdout)[0]["stats64"]
        return {"rx": stats["rx"]["bytes"], "tx": stats["tx"]["bytes"]}

    def holds(self, pid: int) -> bool:
        """Whether process ``pid`` runs in this namespace."""
        return (os.stat(f"/proc/{pid}/ns/net").st_ino
                == os.stat(f"/run/netns/{self.netns}").st_ino)


def _remove_stale() -> None:
    """Remove the namespaces of an earlier run that was killed before its teardown (its
    pid is gone): a namespace outlives the processes that made it."""
    for line in ip("netns", "list").stdout.splitlines():
        match = NAME.fullmatch(line.split()[0]) if line.strip() else None
        if match and not os.path.exists(f"/proc/{match['pid']}"):
            ip("netns", "del", match[0])


@pytest.fixture
def hosts(procs):
    """Two namespaces joined by a veth pair, 10.231.x.1/30 and .2/30; the processes of
    ``procs`` are stopped and both namespaces (the veth with them) removed at the end,
    whatever happened."""
    if shutil.which("ip") is None:
        pytest.skip("no `ip` command (iproute2): cannot make network namespaces")
    _remove_stale()
    pair = next(_pairs)
    names = [f"tlearn-{os.getpid()}-{pair}-{side}" for side in "ab"]
    made = []
    try:
        for name in names:
            out = ip("netns", "add", name)
            if out.returncode != 0:
                pytest.skip(f"`ip netns add` is not permitted here: {out.stderr.strip()}")
            made.append(name)
        subnet = f"10.231.{(os.getpid() + pair) % 256}"
        a = Host(names[0], "veth-a", f"{subnet}.1")
        b = Host(names[1], "veth-b", f"{subnet}.2")
        out = ip("-n", a.netns, "link", "add", a.dev, "type", "veth",
                 "peer", "name", b.dev, "netns", b.netns)
        if out.returncode != 0:
            pytest.skip(f"cannot make a veth pair here: {out.stderr.strip()}")
        for host in (a, b):
            for args in (["addr", "add", f"{host.address}/30", "dev", host.dev],
                         ["link", "set", "lo", "up"],
                         ["link", "set", host.dev, "up", "multicast", "on"],
                         ["route", "add", "224.0.0.0/4", "dev", host.dev]):
                out = ip("-n", host.netns, *args)
                assert out.returncode == 0, f"ip -n {host.netns} {' '.join(args)}: {out.stderr}"
        yield a, b
    finally:
        procs.stop_all()
        left = [f"{name}: {out.stderr.strip()}" for name in made
                if (out := ip("netns", "del", name)).returncode != 0]
        assert not left, f"could not remove the namespaces {left}"


DISCOVERY = {
    "subnet": lambda peer: {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"},
    "static_peers": lambda peer: {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                                  "ROS_STATIC_PEERS": peer},
}


@pytest.mark.timeout(120)
@pytest.mark.parametrize("discovery", sorted(DISCOVERY))
def test_t_learner_converges_on_another_host(hosts, procs, domain_id, record_property,
                                             discovery):
    a, b = hosts
    before = a.counters()

    def env_for(peer: Host) -> dict:
        env = {k: v for k, v in os.environ.items() if k != "ROS_STATIC_PEERS"}
        env.update(DISCOVERY[discovery](peer.address), ROS_DOMAIN_ID=str(domain_id))
        return env

    def node(host, package, executable, params, peer):
        argv = [str(processes.executable(package, executable)), *processes.ros_args(
            params=params)]
        return procs.spawn(host.exec_argv(argv), f"{executable}-{host.dev}", env_for(peer))

    started = time.monotonic()
    env_node = node(a, "tlearn_env", "env_node", {"n": 4, "seed": 1}, b)
    learner = node(b, "tlearn_agent", "t_learner", {"seed": 1}, a)
    probe = procs.spawn(b.exec_argv([sys.executable, "-c", PROBE, str(BOUND)]), "probe",
                        env_for(a))
    while probe.running():
        for proc in (env_node, learner):
            assert proc.running(), f"{proc.label} died:\n{proc.log()}"
        assert time.monotonic() - started < BOUND + 15, "the probe outlived its bound"
        time.sleep(0.1)
    elapsed = time.monotonic() - started
    assert probe.popen.returncode == 0, \
        f"no policy_converged true within {BOUND:g} s ({discovery}):\n{probe.log()}"
    last = json.loads(probe.log().strip().splitlines()[-1])
    assert last["agent"] == "t_learner" and last["final_state"] in (14, 15, 16)
    assert last["total_steps"] >= last["episode"]

    assert a.holds(env_node.pid) and b.holds(learner.pid) and not a.holds(learner.pid)
    after = a.counters()
    # an observation one way and an action the other for every step, each well over 50
    # bytes on the wire; discovery alone is a few kilobytes
    floor = 50 * last["total_steps"]
    grown = {k: after[k] - before[k] for k in after}
    assert min(grown.values()) > floor, \
        f"the veth carried {grown} bytes, less than the {last['total_steps']} steps need"
    record_property("seconds_to_converge", round(elapsed, 2))
    print(f"\n{discovery}: policy_converged after {elapsed:.1f} s over the veth: episode "
          f"{last['episode']}, {last['total_steps']} steps; veth bytes {grown}")
