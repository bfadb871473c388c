"""The simulator node in a process of its own (sim.node_process), as the default ``latctl demo``
runs it: the stack drives it over a private multicast group, and what one process gets by sharing
objects (the node's log records, its truth, fault events, Python log lines) comes back over the pipe."""

from __future__ import annotations

import logging
import socket

import pytest

from controllers.registry import get_setup
from controllers.vehicle_params import default_vehicle
from latctl.demo_runs import run_process_demo
from latctl.stack import node_tx_ids
from reference.trajectories import get_trajectory
from sim.faults import parse_fault
from sim.node_process import NodeProcess, NodeSpec, multicast_problem, private_multicast_bus
from vehicle_io.can_bus import open_bus
from vehicle_io.mcap_read import DriveLog

P = default_vehicle()


def _private_bus() -> dict:
    options = private_multicast_bus()
    problem = multicast_problem(options)
    if problem is not None:
        pytest.skip(f"no multicast on this host: {problem}")
    return options


def test_the_private_bus_stays_on_this_host_and_in_its_group():
    a_opts, b_opts = _private_bus(), private_multicast_bus()
    assert a_opts["channel"].startswith("239.255.") and a_opts["hop_limit"] == 0
    a = open_bus(**a_opts)
    try:
        sock = a._inner._multicast._socket  # python-can's UdpMulticastBus under our echo filter
        assert sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL) == 0  # RFC 1112: not sent on a network
    finally:
        a.shutdown()
    # another demo's group, even on the same port, is not heard
    b_opts["port"] = a_opts["port"]
    assert multicast_problem({**b_opts}) is None
    import can

    a, b = open_bus(**a_opts), open_bus(**b_opts)
    try:
        b.send(can.Message(arbitration_id=0x100, data=b"\x01", is_extended_id=False))
        assert a.recv(0.5) is None
    finally:
        a.shutdown()
        b.shutdown()


@pytest.mark.realtime
@pytest.mark.slow  # a 6 s real-time drive and a child's start (~2 s)
def test_a_process_demo_brings_back_what_one_process_has(tmp_path, caplog):
    log = tmp_path / "p.mcap"
    with caplog.at_level(logging.INFO):
        demo = run_process_demo(get_trajectory("T1"), "T1", get_setup("pid-1"), P, bus_options=_private_bus(),
                                seed=1, t_max_s=6.0,
                                log_path=log, faults=[parse_fault("actuator_fault@3s+0.5s")], engage="auto")
    res, out = demo.result, demo.outcome
    assert demo.node is None and out.error is None
    assert res.engaged[(res.t_s > 1.5) & (res.t_s < 3.0)].all()  # engaged over the bus, from the child's frames
    dis = [tr for tr in res.transitions if tr.to_state == "disengaged"]
    assert dis and "actuator" in dis[0].reason and 3.0 <= dis[0].t_s <= 3.0 + 0.2  # the child's ECU fault
    # the outcome: the child's truth on the shared clock, its fault events, its tick statistics
    assert out.truth is not None and len(out.truth) > 400 and abs(out.truth.t_s[-1] - res.t_s[-1]) < 0.5
    assert [e.phase for e in out.fault_events] == ["start", "end"] and abs(out.fault_events[0].t_s - 3.0) < 0.011
    assert out.stats is not None and out.stats.ticks > 400 and out.distance_m > 1.0  # T1 from standstill: ~3 m
    # the child's drive-log records went to the parent's log, and its Python log lines to its logging
    drive = DriveLog(log)
    assert drive.complete
    _, _, events = drive.messages("/events")
    assert [e["phase"] for e in events if e["kind"] == "sim_fault"] == ["start", "end"]
    assert len(drive.messages("/sim/truth")[2]) > 40
    assert any(r.name.startswith("sim.") and "actuator_fault" in r.getMessage() for r in caplog.records)


def _spec(bus: dict) -> NodeSpec:
    return NodeSpec(bus=bus, own_ids=tuple(node_tx_ids()), trajectory="T1", vehicle=P)


def test_a_child_that_cannot_open_its_bus_says_why():
    node = NodeProcess(_spec({"interface": "socketcan", "channel": "nonexistent0"}))
    with pytest.raises(ValueError, match="the simulator did not start: cannot open CAN bus"):
        node.start()


def test_a_child_stopped_before_its_ticks_start_ends():
    node = NodeProcess(_spec(_private_bus()))
    node.start()
    out = node.stop(10.0)
    assert out.error is None and out.truth is None and not node.running
