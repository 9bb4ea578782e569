"""The network model: channel (loss, bursts, delay, rate), failures, mobility, radio time.

Exact checks where the model is deterministic, statistical ones (binomial bounds at about five
standard deviations, so a correct model fails with negligible probability) where it draws.
"""

from __future__ import annotations

from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coalform import testing
from coalform.algorithms import create
from coalform.allocation import Allocation, check
from coalform.errors import InvalidParameterError
from coalform.network import AgentKind, Engine, Topology, message_type, parse_topology
from coalform.network.channel import ChannelSpec, GilbertElliott, parse_channel
from coalform.network.failures import FailureSchedule, FailureSpec, crash_count, parse_failures
from coalform.network.mobility import MobilitySpec, Waypoint, parse_mobility
from coalform.network.model import Network
from coalform.network.radio import RadioSpec, parse_radio
from coalform.network.topology import geometric_adjacency
from coalform.pipeline import solve
from coalform.problem import generate
from coalform.seeding import run_generators

R, T, S = AgentKind.ROBOT, AgentKind.TASK, AgentKind.SERVICE
PING = message_type("ping", R, R, fields={"x": "int"})  # 16 bytes
TELL = message_type("tell", R, T, fields={"x": "int"})
SAY = message_type("say", R, R, fields={"x": "int"})


def within(count: int, n: int, p: float, sigmas: float = 5.0) -> bool:
    """``count`` successes of ``n`` trials is plausible for probability ``p``."""
    sd = max((n * p * (1 - p)) ** 0.5, 1.0)
    return abs(count - n * p) <= sigmas * sd


def path(n: int) -> Topology:
    return Topology(n, "path", nx.path_graph(n))


def net_engine(topology: Topology, *, m: int = 1, seed: int = 0, **kw: Any) -> Engine:
    rng = np.random.default_rng(seed)
    net = Network(topology, channel_rng=rng, mobility_rng=np.random.default_rng(seed + 1), **kw)
    return Engine(n_robots=topology.n, n_tasks=m, n_services=1, topology=topology, network=net)


# ---------------------------------------------------------------- spec parsers
@pytest.mark.parametrize(
    ("spec", "want"),
    [
        ("loss=0.1", ChannelSpec(loss=0.1)),
        ("delay=1-3, loss=0.05", ChannelSpec(loss=0.05, delay=(1, 3))),
        ("delay=2", ChannelSpec(delay=(2, 2))),
        ("rate=500,burst=2,loss=0.2", ChannelSpec(loss=0.2, burst=2.0, rate=500)),
        ("none", ChannelSpec()),
        ("", ChannelSpec()),
    ],
)
def test_channel_specs(spec: str, want: ChannelSpec) -> None:
    assert parse_channel(spec) == want
    assert parse_channel(str(want)) == want  # the canonical form parses back


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ("loss=1", r"loss must be in \[0, 1\)"),
        ("loss=-0.1", "not a non-negative number"),
        ("loss=x", "not a non-negative number"),
        ("los=0.1", "unknown key 'los'"),
        ("loss=0.1,loss=0.2", "loss given twice"),
        ("loss", "not KEY=VALUE"),
        ("loss=0.1,", "empty item"),
        ("delay=3-1", "has A > B"),
        ("delay=1.5", "not A-B"),
        ("rate=0", "rate must be > 0"),
        ("rate=1.5", "not a whole number"),
        ("burst=0.5,loss=0.1", "burst .* must be >= 1"),
        ("burst=1,loss=0.6", "needs bursts of at least"),
    ],
)
def test_channel_spec_errors(spec: str, match: str) -> None:
    with pytest.raises(InvalidParameterError, match=match):
        parse_channel(spec)


def test_failure_mobility_radio_specs() -> None:
    assert parse_failures("crash=0.05") == FailureSpec(0.05)
    assert parse_failures("rejoin=5,crash=0.1,at=0-9") == FailureSpec(0.1, (0, 9), 5)
    assert parse_failures(str(FailureSpec(0.1, (0, 9), 5))) == FailureSpec(0.1, (0, 9), 5)
    assert parse_mobility("waypoint:0.01") == MobilitySpec(0.01)
    assert parse_mobility("none").static
    assert parse_radio("latency=2ms,rate=250kbps") == RadioSpec()
    assert parse_radio("rate=1Mbps") == RadioSpec(rate_bps=1e6)
    assert parse_radio("latency=500us").latency_s == pytest.approx(5e-4)
    for bad, match in [
        ("crash=1.5", r"crash must be in \[0, 1\]"),
        ("crash=0.1,rejoin=0", "rejoin must be >= 1"),
        ("at=1-2", "crash=F is required"),
        ("crash=0.1,when=3", "unknown key"),
    ]:
        with pytest.raises(InvalidParameterError, match=match):
            parse_failures(bad)
    for bad in ["waypoint", "waypoint:-1", "waypoint:fast", "brownian:0.1", "waypoint:3"]:
        with pytest.raises(InvalidParameterError, match="mobility"):
            parse_mobility(bad)
    for bad in ["latency=2", "rate=250", "rate=250kbits", "latency=2ms,latency=3ms", "speed=1"]:
        with pytest.raises(InvalidParameterError, match="radio"):
            parse_radio(bad)


def test_solve_rejects_bad_specs_before_any_work() -> None:
    p = generate(10, 20, 2, 1, seed=0)
    with pytest.raises(InvalidParameterError, match="channel"):
        solve(p, "service-flow", channel="loss=2")
    with pytest.raises(InvalidParameterError, match="failures"):
        solve(p, "service-flow", failures="crash=2")
    with pytest.raises(InvalidParameterError, match="needs a geometric topology"):
        solve(p, "service-flow", mobility="waypoint:0.1")


@pytest.mark.parametrize(
    ("option", "value"),
    [
        ("--channel", "loss=2"),
        ("--failures", "crash=x"),
        ("--mobility", "waypoint:0.1"),
        ("--radio", "rate=9"),
    ],
)
def test_cli_exits_2_on_a_bad_network_spec(tmp_path: Any, option: str, value: str) -> None:
    from typer.testing import CliRunner

    from coalform.cli import app
    from coalform.problem.io import save_problem

    f = tmp_path / "p.json"
    save_problem(generate(10, 20, 2, 1, seed=0), f)
    res = CliRunner().invoke(app, ["solve", str(f), "-a", "service-flow", option, value])
    assert res.exit_code == 2, res.output


def test_cli_solve_reports_the_network(tmp_path: Any) -> None:
    import json

    from typer.testing import CliRunner

    from coalform.cli import app
    from coalform.problem.io import save_problem

    f = tmp_path / "p.json"
    save_problem(generate(30, 20, 2, 1, seed=0), f)
    args = ["solve", str(f), "-a", "sda-m", "--failures", "crash=0.1,at=0-0", "--json"]
    res = CliRunner().invoke(app, [*args, "--channel", "loss=0.05", "--radio", "rate=1Mbps"])
    doc = json.loads(res.stdout)
    assert len(doc["failed_robots"]) == doc["robots_failed"] == 3
    assert doc["channel"] == "loss=0.05" and doc["radio"] == "latency=2ms,rate=1000kbps"
    for key in (
        "messages_lost",
        "network_time_s",
        "optimal_utility_survivors",
        "percent_utility_survivors",
        "optimal_survivors_proven",
    ):
        assert key in doc
    human = CliRunner().invoke(app, [*args[:-1]])
    assert "survivors' optimum" in human.stdout and "network time" in human.stdout


# ---------------------------------------------------------------- off by default
ALGOS = [
    ("service-flow", (60, 20, 4, 2)),
    ("sda-m", (40, 20, 3, 2)),
    ("rachna", (40, 20, 3, 2)),
    ("rachna-dt", (40, 20, 3, 2)),
    ("grape", (40, 20, 1, 1)),
    ("sda-sco", (12, 30, 2, 1)),
]


def _run(
    name: str, dims: tuple[int, int, int, int], topo: str, network: bool, far_crash: bool = False
) -> tuple[Any, ...]:
    p = generate(*dims, seed=3)
    gens = run_generators(5)
    topology = parse_topology(topo, p.n_robots, gens["topology"])
    net = None
    if network:
        sched = None
        if far_crash:  # a failure schedule nobody reaches: broadcasts carry reach information
            sched = FailureSchedule.draw(
                FailureSpec(0.5, at=(10**6, 10**6)), p.n_robots, np.random.default_rng(0)
            )
        net = Network(topology, channel=ChannelSpec(), failures=sched, channel_rng=gens["channel"])
    eng = Engine(
        n_robots=p.n_robots,
        n_tasks=p.n_tasks,
        n_services=p.service_types,
        topology=topology,
        network=net,
    )
    res = create(name).run(p, engine=eng, rng=gens["algorithm"])
    st_ = eng.stats()
    return (
        res.allocation.task.tolist(),
        res.allocation.service.tolist(),
        st_.rounds,
        st_.bytes,
        st_.messages,
        st_.transmissions,
        dict(st_.bytes_by_type),
        st_.messages_lost,
    )


@pytest.mark.parametrize(("name", "dims"), ALGOS, ids=[a for a, _ in ALGOS])
@pytest.mark.parametrize("topo", ["complete", "geometric:0.5"])
def test_a_perfect_network_model_changes_nothing(
    name: str, dims: tuple[int, int, int, int], topo: str
) -> None:
    """The network path with a perfect channel (and a failure schedule that never strikes)
    gives exactly the allocation, rounds and bytes of the engine without a network."""
    today = _run(name, dims, topo, network=False)
    assert _run(name, dims, topo, network=True) == today
    far = _run(name, dims, topo, network=True, far_crash=True)
    if name in _ROLL_CALL:
        # a failure schedule makes the deployment unreliable (``engine.reliable`` False): the
        # auctions' recovery adds its final roll call, which everyone answers, so only the
        # allocation is the same
        assert far[:2] == today[:2] and far[2] >= today[2]
    elif name == "service-flow":
        # unreliable: the fault-tolerant protocol runs (acknowledged steps, its own draws),
        # losing nothing: the same utility, more rounds and bytes, nothing resent
        p = generate(*dims, seed=3)
        util = [float(p.utilities[sorted({t for t in r[0] if t >= 0})].sum()) for r in (far, today)]
        assert util[0] == util[1] and far[2] > today[2] and far[3] > today[3]
        assert "sf-ack-rs" in far[6] and "sf-ack-rs" not in today[6]
    else:
        assert far == today


_ROLL_CALL = {"sda-m", "sda-sco", "rachna", "rachna-dt"}


def test_solve_with_lossless_specs_equals_solve_without() -> None:
    p = generate(50, 20, 4, 2, seed=1)
    a = solve(p, "service-flow", seed=2).to_row()
    b = solve(p, "service-flow", seed=2, channel="loss=0", failures="crash=0").to_row()
    a.pop("runtime_s"), b.pop("runtime_s")
    a.pop("critical_path_s"), b.pop("critical_path_s")
    assert a == b


# ---------------------------------------------------------------- reproducibility
def _lossy_key(seed: int) -> tuple[Any, ...]:
    p = generate(60, 20, 4, 2, seed=4)
    out = solve(
        p,
        "service-flow",
        seed=seed,
        topology="geometric:0.3",
        channel="loss=0.1,burst=2,delay=0-2,rate=400",
        failures="crash=0.1,at=1-4,rejoin=3",
        mobility="waypoint:0.05",
    )
    row = out.to_row()
    for k in ("runtime_s", "critical_path_s", "optimal_survivors_s"):
        row.pop(k, None)
    alloc = out.allocation
    return (
        tuple(sorted(row.items())),
        out.failed_robots,
        None if alloc is None else (alloc.task.tobytes(), alloc.service.tobytes()),
    )


@pytest.fixture(scope="module")
def spawned() -> Iterator[ProcessPoolExecutor]:
    with testing.spawn_pool() as pool:
        yield pool


def test_seeded_networks_reproduce_also_in_a_spawned_process(
    spawned: ProcessPoolExecutor,
) -> None:
    there = spawned.submit(_lossy_key, 7)
    here = _lossy_key(7)
    assert here == _lossy_key(7)
    assert here != _lossy_key(8)
    assert there.result(timeout=120) == here


# ---------------------------------------------------------------- loss
@pytest.mark.parametrize(("p", "hops"), [(0.1, 1), (0.1, 4), (0.3, 2)])
def test_a_unicast_over_h_hops_arrives_with_probability_one_minus_p_to_the_h(
    p: float, hops: int
) -> None:
    n, k = hops + 1, 4000
    eng = net_engine(path(n), channel=ChannelSpec(loss=p))
    eng.send(PING, src=np.zeros(k, dtype=int), dst=hops, fields={"x": np.arange(k)})
    got = len(eng.deliver().get(PING))
    assert within(got, k, (1 - p) ** hops)
    st_ = eng.stats()
    assert st_.messages == k and st_.messages_lost == k - got
    # lost messages are counted up to the hop where they were lost
    assert got * hops + (k - got) <= st_.transmissions <= k * hops
    if hops > 1:
        assert st_.transmissions < k * hops
    assert st_.bytes == 16 * st_.transmissions


@pytest.mark.parametrize(("p", "hops", "retries"), [(0.1, 1, 0), (0.1, 6, 3), (0.3, 4, 2)])
def test_custody_transfer_loses_a_message_only_where_a_hop_exhausts_its_retries(
    p: float, hops: int, retries: int
) -> None:
    """Hop by hop with ``retries`` resends: arrival ``(1 - p^(retries+1))^h``; every attempt
    and every hop acknowledgement is counted (12 bytes each, in ``custody-ack``)."""
    k = 6000
    eng = net_engine(path(hops + 1), channel=ChannelSpec(loss=p))
    eng.send(PING, src=np.zeros(k, dtype=int), dst=hops, fields={"x": 0}, hop_retries=retries)
    got = len(eng.deliver().get(PING))
    assert within(got, k, (1 - p ** (retries + 1)) ** hops)
    st_ = eng.stats()
    assert st_.messages_lost == k - got
    data = st_.bytes_by_type["ping"] // 16
    acks = st_.bytes_by_type["custody-ack"] // 12
    assert st_.bytes == 16 * data + 12 * acks
    # per hop reached: E[min(Geometric(q), retries + 1)] attempts, q = (1 - p)^2
    q = (1 - p) ** 2
    per_hop = (1 - (1 - q) ** (retries + 1)) / q
    assert abs(data / (k * hops) - per_hop) < 0.05 * per_hop + 0.05
    # each copy that got through is acknowledged: (1 - p) of the attempts
    assert abs(acks / data - (1 - p)) < 0.03
    assert st_.transmissions == data + acks


def test_custody_transfer_costs_one_acknowledgement_per_hop_on_a_perfect_network() -> None:
    for eng in (
        net_engine(path(5), channel=ChannelSpec()),
        Engine(n_robots=5, n_tasks=1, n_services=1, topology=path(5)),
    ):
        eng.send(PING, src=[0, 0, 2], dst=[4, 1, 2], fields={"x": 0}, hop_retries=3)
        assert len(eng.deliver().get(PING)) == 3
        st_ = eng.stats()
        # 4 + 1 + 1 (a message to oneself is one transmission, no radio hop, no ack)
        assert st_.bytes_by_type["ping"] == 16 * 6
        assert st_.bytes_by_type["custody-ack"] == 12 * 5
    with pytest.raises(ValueError, match="hop_retries"):
        eng.send(PING, src=0, dst=1, fields={"x": 0}, hop_retries=-1)


def test_custody_transfer_reproduces_and_routes_nothing_through_a_down_robot() -> None:
    def run(seed: int) -> tuple[int, int, int]:
        sched = FailureSchedule(6, np.array([3]), np.array([0]), np.array([-1]))
        eng = net_engine(path(6), channel=ChannelSpec(loss=0.2), seed=seed, failures=sched)
        eng.send(PING, src=np.zeros(300, dtype=int), dst=2, fields={"x": 0}, hop_retries=2)
        eng.send(SAY, src=np.zeros(10, dtype=int), dst=5, fields={"x": 0}, hop_retries=2)
        got = eng.deliver()
        assert len(got.get(SAY)) == 0  # robot 3 is down: no route past it
        st_ = eng.stats()
        return len(got.get(PING)), st_.bytes, st_.messages_lost

    assert run(4) == run(4)
    assert run(4) != run(5)
    assert run(4)[2] >= 10


def test_messages_between_agents_on_one_robot_are_never_lost() -> None:
    eng = net_engine(Topology(2), channel=ChannelSpec(loss=0.9))
    eng.send(TELL, src=np.zeros(500, dtype=int), dst=0, fields={"x": 0})  # task 0 on robot 0
    assert len(eng.deliver().get(TELL)) == 500


def test_bursts_keep_the_mean_loss_and_last_l_rounds_on_average() -> None:
    p, burst = 0.2, 4.0
    ge = GilbertElliott(400, loss=p, burst=burst, rng=np.random.default_rng(3))
    states = []
    for _ in range(500):
        states.append(ge.bad.copy())
        ge.step()
    bad = np.array(states)  # rounds x robots
    assert abs(bad.mean() - p) < 0.01
    # mean length of the runs of bad rounds, per robot
    padded = np.vstack([np.zeros((1, 400), bool), bad, np.zeros((1, 400), bool)]).astype(int)
    starts = (np.diff(padded, axis=0) == 1).sum()
    assert abs(bad.sum() / starts - burst) < 0.3


def test_burst_losses_come_in_runs_through_the_engine() -> None:
    """One message per round from each robot: losses are correlated in time (a sender's radio
    stays bad for ``L`` rounds on average), independent losses are not."""

    def runs(spec: ChannelSpec) -> tuple[float, float]:
        eng = net_engine(Topology(50), channel=spec, seed=11)
        lost = []
        for _ in range(300):
            eng.send(PING, src=np.arange(50), dst=(np.arange(50) + 1) % 50, fields={"x": 0})
            got = np.zeros(50, bool)
            got[eng.deliver().get(PING).src] = True
            lost.append(~got)
        arr = np.array(lost).astype(int)
        padded = np.vstack([np.zeros((1, 50), int), arr, np.zeros((1, 50), int)])
        return arr.mean(), arr.sum() / (np.diff(padded, axis=0) == 1).sum()

    rate_b, mean_run_b = runs(ChannelSpec(loss=0.2, burst=5.0))
    rate_i, mean_run_i = runs(ChannelSpec(loss=0.2))
    assert abs(rate_b - 0.2) < 0.03 and abs(rate_i - 0.2) < 0.02
    assert abs(mean_run_b - 5.0) < 0.8
    assert abs(mean_run_i - 1.25) < 0.1  # independent: runs of 1 / (1 - p)


# ---------------------------------------------------------------- delay
def test_delays_are_uniform_in_a_b_and_reorder_messages() -> None:
    eng = net_engine(Topology(3), channel=ChannelSpec(delay=(1, 3)))
    k = 3000
    eng.send(PING, src=np.zeros(k, dtype=int), dst=1, fields={"x": np.arange(k)})
    arrivals = {}
    for _ in range(6):
        b = eng.deliver().get(PING)
        arrivals[eng.round - 1] = b.fields["x"]
    assert len(arrivals[0]) == 0 and sum(len(v) for v in arrivals.values()) == k
    for r in (1, 2, 3):
        assert within(len(arrivals[r]), k, 1 / 3)
    order = np.concatenate([arrivals[r] for r in sorted(arrivals)])
    assert not np.all(np.diff(order) > 0)  # out of posting order
    assert eng.idle


# ---------------------------------------------------------------- rate
def test_rate_limit_queues_behind_a_token_bucket() -> None:
    """16-byte messages, 40 bytes per round: credit 40 sends 3 (debt 8), then 32 sends 2, ..."""
    eng = net_engine(Topology(2), channel=ChannelSpec(rate=40))
    eng.send(PING, src=np.zeros(10, dtype=int), dst=1, fields={"x": np.arange(10)})
    seen, bytes_after = [], []
    for _ in range(5):
        seen.append(eng.deliver().get(PING).fields["x"].tolist())
        bytes_after.append(eng.stats().bytes)
    assert seen == [[0, 1, 2], [3, 4], [5, 6, 7], [8, 9], []]
    assert bytes_after == [48, 80, 128, 160, 160]  # counted when transmitted
    assert eng.idle


def test_rate_limit_is_per_robot_and_long_run_throughput_is_the_rate() -> None:
    eng = net_engine(Topology(3), channel=ChannelSpec(rate=100))
    eng.send(PING, src=np.repeat([0, 1], 100), dst=2, fields={"x": 0})
    per_round = []
    while not eng.idle:
        b = eng.deliver().get(PING)
        per_round.append(np.bincount(b.src, minlength=3)[:2].tolist())
    assert all(a == b for a, b in per_round)  # the two robots share nothing
    assert abs(len(per_round) - 100 * 16 / 100) <= 1


# ---------------------------------------------------------------- failures
def test_failure_schedule_draws() -> None:
    rng = np.random.default_rng(0)
    s = FailureSchedule.draw(FailureSpec(0.1, at=(5, 9)), 1000, rng)
    assert len(s.robots) == 100 and len(np.unique(s.robots)) == 100
    assert s.crash_round.min() >= 5 and s.crash_round.max() <= 9
    for r in range(5, 10):
        assert within(int((s.crash_round == r).sum()), 100, 0.2)
    # the same draw with another window: same robots, crash rounds at the same fractions
    t = FailureSchedule.draw(FailureSpec(0.1), 1000, np.random.default_rng(0), window=(0, 99))
    assert np.array_equal(s.robots, t.robots)
    assert np.array_equal(s.crash_round - 5, t.crash_round // 20)
    with pytest.raises(InvalidParameterError, match="window"):
        FailureSchedule.draw(FailureSpec(0.1), 10, rng)


@pytest.mark.parametrize(
    ("fraction", "n", "want"),
    [
        (0.05, 50, 3),  # 2.5: half up (the case; round-half-even would give 2)
        (0.05, 30, 2),  # 1.5 -> 2 (half-even would give 2 too)
        (0.05, 70, 4),  # 3.5 -> 4
        (0.01, 1000, 10),
        (0.05, 1000, 50),
        (0.285, 100, 29),  # 28.5 exactly in decimal; 28.499999999999996 in floating point
        (0.145, 100, 15),  # 14.5 (14.499999999999998 in floating point)
        (0.014, 100, 1),  # 1.4 -> 1
        (0.016, 100, 2),  # 1.6 -> 2
        (0.999, 3, 3),  # 2.997 -> 3
        (0.0, 10, 0),
        (1e-9, 10**6, 0),  # 0.001 -> 0
    ],
)
def test_crash_count_rounds_half_up_on_the_decimal_fraction(
    fraction: float, n: int, want: int
) -> None:
    assert crash_count(fraction, n) == want
    s = FailureSchedule.draw(FailureSpec(fraction, at=(0, 0)), n, np.random.default_rng(0))
    assert len(s.robots) == want


def test_a_down_robot_neither_sends_nor_receives_until_it_rejoins() -> None:
    sched = FailureSchedule(
        3, np.array([1]), np.array([1]), np.array([3])
    )  # robot 1 down in rounds 1 and 2
    eng = net_engine(Topology(3), failures=sched)
    heard = []
    for _ in range(4):
        eng.send(PING, src=[0, 1], dst=[1, 0], fields={"x": [0, 1]})
        eng.broadcast(SAY, [0], scope="all", fields={"x": 0})
        inbox = eng.deliver()
        _, recv = inbox.get(SAY).heard()
        heard.append((inbox.get(PING).src.tolist(), sorted(recv.tolist())))
    assert heard == [
        ([0, 1], [1, 2]),
        ([], [2]),  # robot 1's message never left; robot 0's to it was lost
        ([], [2]),
        ([0, 1], [1, 2]),
    ]
    st_ = eng.stats()
    assert st_.messages == 4 + 2 * 2 + 2  # 2 unicasts + 1 broadcast a round, 1 fewer when down
    assert st_.messages_lost == 2


def test_agents_go_down_with_their_host_and_can_be_rehosted() -> None:
    sched = FailureSchedule(4, np.array([2]), np.array([0]), np.array([-1]))
    eng = net_engine(Topology(4), m=4, failures=sched)  # task j on robot j
    eng.send(TELL, src=0, dst=[1, 2], fields={"x": [1, 2]})
    assert eng.deliver().get(TELL).dst.tolist() == [1]
    eng.rehost(T, [2], [3])
    eng.send(TELL, src=0, dst=[1, 2], fields={"x": [1, 2]})
    assert eng.deliver().get(TELL).dst.tolist() == [1, 2]
    with pytest.raises(ValueError, match="robots are their own hosts"):
        eng.rehost(R, [0], [1])


def test_crashes_partition_a_path_and_routes_around_nothing() -> None:
    sched = FailureSchedule(5, np.array([2]), np.array([0]), np.array([-1]))
    eng = net_engine(path(5), failures=sched)
    eng.send(PING, src=[0, 0, 3], dst=[1, 4, 4], fields={"x": 0})
    eng.broadcast(SAY, [0], scope="all", fields={"x": 0})
    inbox = eng.deliver()
    assert inbox.get(PING).dst.tolist() == [1, 4]  # 0 -> 4 has no route
    _, recv = inbox.get(SAY).heard()
    assert recv.tolist() == [1]  # a flood stays in the sender's component
    st_ = eng.stats()
    assert st_.messages_lost == 1
    assert st_.transmissions == 1 + 0 + 1 + 2  # the flood: the 2 robots up in its component


def test_the_crash_schedule_is_paired_across_algorithms() -> None:
    p = generate(80, 20, 1, 1, seed=2)
    outs = [
        solve(p, name, seed=s, network_seed=42, failures="crash=0.1,at=0-1")
        for name, s in [("service-flow", 1), ("grape", 2), ("rachna", 3)]
    ]
    assert len(outs[0].failed_robots) == 8
    assert all(o.failed_robots == outs[0].failed_robots for o in outs)
    assert all(o.optimal_utility_survivors == outs[0].optimal_utility_survivors for o in outs)
    other = solve(p, "service-flow", seed=1, network_seed=43, failures="crash=0.1,at=0-1")
    assert other.failed_robots != outs[0].failed_robots


def test_default_crash_window_is_the_first_half_of_the_lossless_run() -> None:
    p = generate(80, 20, 4, 2, seed=2)
    name = "sda-m"  # ends by its own rule under crashes
    lossless = solve(p, name, seed=1)
    given_ = solve(p, name, seed=1, failures="crash=0.1", lossless_rounds=lossless.rounds)
    made = solve(p, name, seed=1, failures="crash=0.1")
    assert given_.failed_robots == made.failed_robots and len(made.failed_robots) == 8
    explicit = solve(p, name, seed=1, failures=f"crash=0.1,at=0-{(lossless.rounds + 1) // 2 - 1}")
    same = {**made.to_row(), **_timings(explicit), "failures": explicit.failures}
    assert explicit.to_row() == same
    assert explicit.failed_robots == made.failed_robots


def _timings(out: Any) -> dict[str, Any]:
    row = out.to_row()
    return {k: row[k] for k in ("runtime_s", "critical_path_s", "optimal_survivors_s") if k in row}


def test_the_checker_rejects_an_allocation_using_a_crashed_robot() -> None:
    p = generate(10, 20, 2, 1, seed=0)
    alloc = solve(p, "optimal").allocation
    assert alloc is not None
    used = int(p.robot_ids[np.flatnonzero(alloc.task >= 0)[0]])
    idle = [int(i) for i in p.robot_ids[alloc.task < 0]]
    assert check(p, alloc, failed=idle).feasible
    bad = check(p, alloc, failed=[used])
    assert not bad.feasible and "crashed" in bad.violations[0]
    with pytest.raises(InvalidParameterError, match="not robot ids"):
        check(p, alloc, failed=[10**6])
    assert check(p, Allocation.empty(p.n_robots), failed=list(p.robot_ids)).feasible


def test_survivors_optimum_is_the_optimum_without_the_failed_robots() -> None:
    from coalform.optimum import optimal, optimal_utility_survivors
    from coalform.problem import Problem

    p = generate(30, 20, 3, 2, seed=5)
    failed = np.array([0, 3, 7, 11])
    keep = np.setdiff1d(np.arange(30), failed)
    direct = optimal(Problem.from_arrays(p.capability[keep], p.requirements, p.utilities))
    assert optimal_utility_survivors(p, failed) == (direct.utility, direct.proven)
    assert optimal_utility_survivors(p, np.arange(30)) == (0.0, True)


# ---------------------------------------------------------------- who hears broadcasts
@st.composite
def degraded(draw: st.DrawFn) -> tuple[Topology, np.ndarray, np.ndarray, np.ndarray]:
    n = draw(st.integers(2, 10))
    complete = draw(st.booleans())
    if complete:
        topo = Topology(n)
    else:
        seed = draw(st.integers(0, 1000))
        g = nx.connected_watts_strogatz_graph(n, 2 if n < 4 else 3, 0.5, seed=seed)
        topo = Topology(n, "sw", g)
    down = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)))
    senders = np.array(draw(st.lists(st.integers(0, n - 1), min_size=1, max_size=8)))
    keys = np.array(draw(st.lists(st.integers(0, 3), min_size=len(senders), max_size=8)))
    return topo, down, senders, keys[: len(senders)]


@settings(max_examples=80, deadline=None)
@given(degraded(), st.sampled_from(["all", "neighbours"]))
def test_who_hears_a_broadcast_on_a_degraded_network(
    case: tuple[Topology, np.ndarray, np.ndarray, np.ndarray], scope: str
) -> None:
    """``heard`` and ``best_heard`` agree with a brute-force reading of the rules."""
    topo, down, senders, keys = case
    n = topo.n
    sched = FailureSchedule(
        n,
        np.flatnonzero(down),
        np.zeros(int(down.sum()), np.int64),
        np.full(int(down.sum()), -1, np.int64),
    )
    eng = net_engine(topo, failures=sched if down.any() else None)
    if not down.any():  # force reach information through a schedule that never strikes
        far = FailureSchedule(n, np.array([0]), np.array([10**6]), np.array([-1]))
        eng = net_engine(topo, failures=far)
    eng.broadcast(SAY, senders, scope=scope, fields={"x": keys})  # type: ignore[arg-type]
    b = eng.deliver().get(SAY)
    up = ~down
    g = topo.networkx().subgraph(np.flatnonzero(up).tolist())
    comp = {v: i for i, c in enumerate(nx.connected_components(g)) for v in c}
    want = set()
    kept = np.flatnonzero(up[senders])
    for k, s in enumerate(senders[kept].tolist()):
        for r in range(n):
            if r == s or not up[r]:
                continue
            if scope == "all":
                ok = comp[r] == comp[s]
            else:
                ok = topo.complete or topo.networkx().has_edge(s, r)
            if ok:
                want.add((k, r))
    msg, recv = b.heard()
    assert set(zip(msg.tolist(), recv.tolist(), strict=True)) == want
    assert len(msg) == len(want)
    best = b.best_heard(b.fields["x"].astype(float))
    for r in range(n):
        mine = [k for k, rr in want if rr == r]
        if not mine:
            assert best[r] == -1
        else:
            top = max(int(b.fields["x"][k]) for k in mine)
            assert best[r] in mine and b.fields["x"][best[r]] == top
            assert best[r] == min(k for k in mine if b.fields["x"][k] == top)


# ---------------------------------------------------------------- mobility
def test_waypoint_moves_at_speed_v_and_stays_in_the_square() -> None:
    w = Waypoint(
        np.random.default_rng(0).random((500, 2)), speed=0.02, rng=np.random.default_rng(1)
    )
    for _ in range(200):
        before = w.positions.copy()
        w.step()
        step = np.linalg.norm(w.positions - before, axis=1)
        assert np.all(step <= 0.02 + 1e-12)
        assert np.mean(np.isclose(step, 0.02)) > 0.9
        assert np.all((w.positions >= 0) & (w.positions <= 1))


def test_geometric_adjacency_matches_networkx() -> None:
    topo = parse_topology("geometric:0.2", 300, np.random.default_rng(4))
    assert topo.positions is not None and topo.radius == 0.2
    adj = geometric_adjacency(topo.positions, 0.2)
    ours = {(int(i), int(j)) for i, j in zip(*adj.nonzero(), strict=True) if i < j}
    assert ours == {(min(e), max(e)) for e in topo.graph.edges}


def test_moving_robots_change_links_hops_and_partition() -> None:
    topo = parse_topology("geometric:0.25", 40, np.random.default_rng(2))
    eng = net_engine(topo, mobility=MobilitySpec(0.05), seed=3)
    assert eng.topology is topo or eng.topology.adjacency.nnz == topo.adjacency.nnz
    hop_sets, parts, lost = [], [], []
    for _ in range(60):
        now = eng.topology
        hop_sets.append(now.hops(np.zeros(39, dtype=int), np.arange(1, 40)).tolist())
        parts.append(len(np.unique(now.components())))
        before = eng.stats().messages_lost
        eng.send(PING, src=0, dst=np.arange(1, 40), fields={"x": 0})
        got = len(eng.deliver().get(PING))
        lost.append(eng.stats().messages_lost - before)
        assert got + lost[-1] == 39
        unreachable = sum(h < 0 for h in hop_sets[-1])
        assert lost[-1] == unreachable  # a unicast with no route is lost, the rest arrive
    assert len({tuple(h) for h in hop_sets}) > 30  # hop counts change
    split = [i for i, c in enumerate(parts) if c > 1]
    assert split and 1 in parts[split[0] :]  # a partition appears, and later heals
    assert sum(lost) > 0


def test_mobility_needs_a_geometric_topology() -> None:
    with pytest.raises(InvalidParameterError, match="geometric"):
        Network(Topology(5), mobility=MobilitySpec(0.1), mobility_rng=np.random.default_rng(0))


# ---------------------------------------------------------------- radio time
def test_network_time_follows_the_documented_formula() -> None:
    radio = RadioSpec(latency_s=0.002, rate_bps=8000.0)  # 1 byte per ms
    eng = Engine(n_robots=4, n_tasks=1, n_services=1, topology=path(4), radio=radio)
    eng.send(PING, src=[0, 0, 1], dst=[3, 1, 2], fields={"x": 0})  # robot 0: 32 B; 3 hops
    eng.deliver()
    t1 = 32 * 8 / 8000 + 0.002 * 3
    assert eng.stats().network_time_s == pytest.approx(t1)
    eng.deliver()  # an empty round takes no time
    eng.broadcast(SAY, [1], scope="neighbours", fields={"x": 0})
    eng.deliver()
    assert eng.stats().network_time_s == pytest.approx(t1 + 16 * 8 / 8000 + 0.002)
    eng.broadcast(SAY, [1], scope="all", fields={"x": 0})  # a flood: the diameter, 3 hops
    assert eng.stats().network_time_s == pytest.approx(
        t1 + 16 * 8 / 8000 + 0.002 + 16 * 8 / 8000 + 0.006
    )


MS = RadioSpec(latency_s=0.002, rate_bps=8000.0)  # 1 byte per ms, 2 ms per transmission


def radio_engine(topology: Topology, network: bool, *, m: int = 1, **kw: Any) -> Engine:
    """An engine with the 1-byte-per-ms radio: on the perfect network (``network=False``) or
    on a network model (a channel with the given ``kw``) over ``topology``."""
    net = None
    if network:
        rng = np.random.default_rng(0)
        net = Network(topology, channel_rng=rng, mobility_rng=np.random.default_rng(1), **kw)
    n = topology.n
    return Engine(n_robots=n, n_tasks=m, n_services=1, topology=topology, network=net, radio=MS)


@pytest.mark.parametrize("network", [False, True], ids=["perfect", "network-model"])
def test_radio_time_counts_custody_acknowledgements_by_hand(network: bool) -> None:
    # one 16-byte ping from robot 0 to robot 3 on a 4-robot path, with custody transfer:
    # 0 -> 1, ack 1 -> 0, 1 -> 2, ack 2 -> 1, 2 -> 3, ack 3 -> 2 (the destination's): six
    # transmissions one after another, 6 x 2 ms; robot 0 transmits its 16 bytes (16 ms), the
    # destination its 12-byte acknowledgement (relays are not charged: module docstring)
    eng = radio_engine(path(4), network)
    eng.send(PING, src=0, dst=3, fields={"x": 0}, hop_retries=3)
    eng.deliver()
    st = eng.stats()
    assert st.network_time_s == pytest.approx(0.016 + 6 * 0.002)  # was 0.016 + 3 * 0.002
    assert st.bytes == st.radio_bytes == 3 * 16 + 3 * 12
    # one hop: data and acknowledgement, 2 x 2 ms; robot 1's ack (12 B) below robot 0's 16 B
    eng.send(PING, src=0, dst=1, fields={"x": 0}, hop_retries=0)
    eng.deliver()
    assert eng.stats().network_time_s == pytest.approx(0.028 + 0.016 + 2 * 0.002)
    # the destination's acknowledgements are its own transmissions: on the complete network
    # robot 3 acknowledges three pings (36 B, the busiest) while each sender sends one (16 B)
    eng = radio_engine(Topology(4), network)
    eng.send(PING, src=[0, 1, 2], dst=3, fields={"x": 0}, hop_retries=1)
    eng.deliver()
    assert eng.stats().network_time_s == pytest.approx(0.036 + 2 * 0.002)
    assert eng.stats().radio_bytes == 3 * 16 + 3 * 12


@pytest.mark.parametrize("network", [False, True], ids=["perfect", "network-model"])
def test_agents_on_one_robot_talk_off_the_air(network: bool) -> None:
    # 2 robots, 2 task agents: task agent j on robot j. Robot 0 -> task 0 is 0 hops.
    eng = radio_engine(Topology(2), network, m=2)
    eng.send(TELL, src=0, dst=0, fields={"x": 1})
    eng.deliver()
    st = eng.stats()
    assert (st.bytes, st.transmissions, st.radio_bytes) == (16, 1, 0)  # the paper's count kept
    assert st.network_time_s == 0.0  # nothing on the air
    eng.send(TELL, src=[0, 0], dst=[0, 1], fields={"x": 1}, hop_retries=3)
    eng.deliver()
    st = eng.stats()
    assert (st.bytes, st.radio_bytes) == (16 + 32 + 12, 16 + 12)  # one hop, one ack
    assert st.network_time_s == pytest.approx(0.016 + 2 * 0.002)  # robot 0 airs 16 B, not 32


def test_radio_time_under_loss_is_every_attempt_and_acknowledgement() -> None:
    # at an infinitely fast rate the round lasts its transmissions' latency: for one message
    # with custody transfer, every attempt (its bytes / 16) and every acknowledgement (/ 12)
    fast = RadioSpec(latency_s=0.001, rate_bps=1e15)
    seen = set()
    for seed in range(40):
        rng, topo = np.random.default_rng(seed), path(6)
        net = Network(topo, channel=ChannelSpec(loss=0.3), channel_rng=rng)
        eng = Engine(n_robots=6, n_tasks=1, n_services=1, topology=topo, network=net, radio=fast)
        eng.send(PING, src=0, dst=5, fields={"x": 0}, hop_retries=2)
        eng.deliver()
        st = eng.stats()
        data, acks = st.bytes_by_type["ping"] // 16, st.bytes_by_type.get("custody-ack", 0) // 12
        assert st.network_time_s == pytest.approx(0.001 * (data + acks), abs=1e-9)
        assert st.radio_bytes == st.bytes
        seen.add((data, acks))
    assert len(seen) > 5  # resends and lost acknowledgements did happen


def test_outcome_reports_the_network_fields() -> None:
    p = generate(60, 20, 4, 2, seed=1)
    out = solve(p, "service-flow", channel="loss=0.1", failures="crash=0.1,at=0-2")
    assert out.robots_failed == 6 and len(out.failed_robots) == 6
    assert set(out.failed_robots) <= set(p.robot_ids.tolist())
    assert out.messages_lost > 0 and out.network_time_s > 0
    assert out.optimal_utility_survivors is not None
    assert out.optimal_utility_survivors <= (out.optimal_utility or 0)
    if out.status.value == "ok":
        assert out.percent_utility_survivors == pytest.approx(
            100 * out.utility / out.optimal_utility_survivors
        )
    assert out.channel == "loss=0.1" and out.failures == "crash=0.1,at=0-2"


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.05, 0.5))
def test_the_survivors_optimum_equals_brute_force(seed: int, fraction: float) -> None:
    from coalform.optimum import survivors_optimum
    from coalform.problem import Problem

    p = generate(16, 50, 3, 2, seed=seed)
    rng = np.random.default_rng(seed)
    keep = rng.random(16) >= fraction
    sub = Problem.from_arrays(p.capability[keep], p.requirements, p.utilities)
    value, proven, _ = survivors_optimum(sub)
    assert proven and value == _brute_force_utility(sub)


def _brute_force_utility(problem: Any) -> int:
    """The best utility over every subset of tasks that the type flow can staff at once."""
    import itertools

    from coalform.optimum import type_service_flow
    from coalform.problem import Problem

    best, m = 0, problem.n_tasks
    for size in range(m, 0, -1):
        for keep in itertools.combinations(range(m), size):
            idx = list(keep)
            util = int(problem.utilities[idx].sum())
            if util <= best:
                continue
            sub = Problem.from_arrays(
                problem.capability, problem.requirements[idx], problem.utilities[idx]
            )
            if type_service_flow(sub)[0] == int(sub.requirements.sum()):
                best = util
    return best


def test_engine_reliable_is_a_deployment_fact() -> None:
    """``engine.reliable``: True without a network model or with a perfect one; False once the
    channel loses or delays, robots move, or a failure schedule exists (struck or not)."""
    p = generate(30, 20, 3, 1, seed=1)
    gens = run_generators(1)
    topology = parse_topology("geometric:0.6", p.n_robots, gens["topology"])

    def engine(**kw: Any) -> Engine:
        net = Network(topology, channel_rng=gens["channel"], **kw) if kw else None
        return Engine(
            n_robots=p.n_robots, n_tasks=p.n_tasks, n_services=3, topology=topology, network=net
        )

    assert engine().reliable
    assert engine(channel=ChannelSpec()).reliable
    assert not engine(channel=parse_channel("loss=0.1")).reliable
    far = FailureSchedule.draw(
        FailureSpec(0.5, at=(10**6, 10**6)), p.n_robots, np.random.default_rng(0)
    )
    assert not engine(failures=far).reliable


def test_the_centralised_optimum_does_not_apply_under_failures() -> None:
    """``optimal`` exchanges no messages, so it cannot learn which robots crash: under failures
    it is not applicable (the survivors' optimum is the reference); a channel alone changes
    nothing for it."""
    problem = generate(60, 10, 5, 3, seed=2)
    out = solve(problem, "optimal", failures="crash=0.05", seed=1)
    assert out.status.value == "not_applicable"
    assert "survivors' optimum" in out.message
    lossy = solve(problem, "optimal", channel="loss=0.2", seed=1)
    assert lossy.status.value == "ok" and lossy.percent_utility == 100.0
