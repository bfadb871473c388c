"""The live view (issue #16): a Foxglove WebSocket client (tests/support/foxglove_client.py, on the
``websockets`` library, per the published protocol) against ``FoxgloveLive`` fed by the drive logger.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time

import jsonschema
import pytest
from mcap.reader import make_reader

from controllers.registry import get_setup
from controllers.vehicle_params import default_vehicle
from latctl.demo_runs import run_virtual_demo
from reference.trajectories import get_trajectory
from tests.support.foxglove_client import FoxgloveClient, Received
from vehicle_io import log_schema as ls
from vehicle_io.engage import EngageMachine
from vehicle_io.foxglove_live import FoxgloveLive, LiveAddress
from vehicle_io.mcap_log import DriveLogger

_ISOLATED = "LATCTL_TEST_ISOLATED"
"""Set to this module's name in the child interpreter that runs an isolated scenario."""

ANY_PORT = LiveAddress("127.0.0.1", 0)


def _by_topic(got: Received) -> dict[str, list[tuple[int, bytes]]]:
    return {c["topic"]: got.messages.get(cid, []) for cid, c in got.channels.items()}


def _validator(schema_text: str):
    schema = json.loads(schema_text)
    cls = jsonschema.validators.validator_for(schema, default=jsonschema.Draft7Validator)
    cls.check_schema(schema)
    return cls(schema)


def _wait(cond, timeout_s: float = 5.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


@pytest.fixture
def live_pair():
    """A live server and a logger without a file feeding it (the channels of a drive with a DBC)."""
    from vehicle_io.can_codec import CanCodec

    live = FoxgloveLive(ANY_PORT)
    logger = DriveLogger(None, dbc_path=CanCodec().dbc_path, live=(live,))
    yield live, logger
    logger.close()
    live.stop()


@pytest.mark.realtime
@pytest.mark.slow
def test_a_protocol_client_gets_every_channel_of_the_log_valid_and_engages_through_the_machine(tmp_path):
    """A demo (T1, pid-1, --engage button, 2x speed, 10 s) with a log and a live server with control
    on; the client connects before the drive, subscribes to every channel as it is advertised,
    sends engage once cycles arrive and cancel once it has seen the engagement on /control/engage.

    - the advertised channels are the log's: the same topics, schema names and schema texts
      (one channel table for both), /sim/truth included;
    - every channel delivers at least one message (the 20 Hz and CAN channels hundreds, the
      reference path once: sent again on subscription), each valid under its advertised schema;
    - a live /control/cycle message is byte-identical to the log's at the same log time (one
      publisher, one encoding);
    - the request went through the engage machine: its transitions name the foxglove request and
      the cancel, and the client received them on /control/engage and /log."""
    log = tmp_path / "live.mcap"
    live = FoxgloveLive(ANY_PORT, control=True)
    result: dict = {}

    def client() -> None:
        try:
            c = FoxgloveClient(live.port)

            def topic_msgs(got, topic):
                return next((got.messages.get(i, []) for i, ch in got.channels.items() if ch["topic"] == topic), [])

            c.pump(30.0, until=lambda g: len(topic_msgs(g, ls.TOPIC_CYCLE)) >= 10)
            req = c.advertise(ls.TOPIC_ENGAGE_REQUEST, ls.ENGAGE_REQUEST["title"])
            c.publish(req, {"request": "engage"})
            c.pump(10.0, until=lambda g: any(b'"to":"engaged"' in m for _, m in topic_msgs(g, ls.TOPIC_ENGAGE)))
            c.publish(req, {"request": "cancel"})
            c.pump(10.0, until=lambda g: any(b'"to":"disengaged"' in m for _, m in topic_msgs(g, ls.TOPIC_ENGAGE)))
            c.pump(1.0)
            result["got"] = c.got
            c.close()
        except Exception as exc:  # noqa: BLE001 - re-raised in the test's thread
            result["error"] = exc

    th = threading.Thread(target=client)
    th.start()
    try:
        demo = run_virtual_demo(get_trajectory("T1"), get_setup("pid-1"), default_vehicle(), speedup=2.0,
                                t_max_s=10.0, engage="button", log_path=log, live=live)
    finally:
        th.join(30.0)
        stats = live.stop()
    assert "error" not in result, result.get("error")
    got: Received = result["got"]

    with open(log, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        logged = {ch.topic: (summary.schemas[ch.schema_id].name, summary.schemas[ch.schema_id].data.decode())
                  for ch in summary.channels.values()}
        f.seek(0)
        cycles_in_log = {m.log_time: m.data for _, ch, m in make_reader(f).iter_messages(topics=[ls.TOPIC_CYCLE])}
    advertised = {c["topic"]: (c["schemaName"], c["schema"]) for c in got.channels.values()}
    assert advertised == logged
    assert ls.TOPIC_SIM_TRUTH in advertised and all(c["encoding"] == "json" for c in got.channels.values())

    by_topic = _by_topic(got)
    for cid, ch in got.channels.items():
        msgs = got.messages.get(cid, [])
        assert msgs, f"nothing received on {ch['topic']}"
        v = _validator(ch["schema"])
        for _, payload in msgs:
            v.validate(json.loads(payload))
    live_cycles = by_topic[ls.TOPIC_CYCLE]
    assert len(live_cycles) >= 50
    assert all(cycles_in_log[t] == payload for t, payload in live_cycles)

    reasons = [tr.reason for tr in demo.stack.loop.engage.transitions]
    assert reasons[0].startswith("foxglove request") and reasons[1] == "cancelled by the driver (foxglove)"
    engage_live = [json.loads(p) for _, p in by_topic[ls.TOPIC_ENGAGE]]
    assert [(e["to"], e["reason"]) for e in engage_live] == [("engaged", reasons[0]), ("disengaged", reasons[1])]
    log_lines = [json.loads(p)["message"] for _, p in by_topic[ls.TOPIC_LOG]]
    assert "engaged -> disengaged: cancelled by the driver (foxglove)" in log_lines
    assert stats.requests_accepted == 2 and stats.clients == 1 and demo.stack.logger.status().dropped_total == 0


@pytest.mark.parametrize("control", [False, True])
def test_engage_requests_are_refused_without_control_and_reach_the_machine_with_it(control):
    """Without control the SDK refuses the client's channel (a status message of level error to
    the client) and the engage machine gets nothing: a cycle with every check passing stays
    disengaged with no event. With control, engage then cancel reach the machine with source
    ``foxglove``: it engages and disengages on its own rules (settle time 0 here), and a message
    that is not a request is counted and ignored."""
    live = FoxgloveLive(ANY_PORT, control=control)
    live.open(ls.channel_table())
    machine = EngageMachine(settle_s=0.0)
    live.attach_engage(machine, lambda: 1.0)
    c = FoxgloveClient(live.port)
    try:
        c.pump(5.0, until=lambda g: len(g.channels) == len(ls.FIXED_TOPICS))
        assert c.got.server_info is not None
        assert ("clientPublish" in c.got.server_info["capabilities"]) == control  # the spec's capability name
        req = c.advertise(ls.TOPIC_ENGAGE_REQUEST, ls.ENGAGE_REQUEST["title"])
        c.publish(req, {"request": "engage"})
        if not control:
            c.pump(5.0, until=lambda g: g.status)
            assert c.got.status and c.got.status[0]["level"] == 2  # ERROR (protocol spec: 0 info, 1 warning, 2 error)
            time.sleep(0.2)
            assert machine.update(1.0, {}) is None and not machine.engaged and machine.take_events() == []
            assert live.stats().requests_accepted == 0
            return
        assert _wait(lambda: live.stats().requests_accepted == 1)
        tr = machine.update(1.0, {})
        assert tr is not None and tr.to_state == "engaged" and tr.reason.startswith("foxglove request")
        assert [e.message for e in machine.take_events()] == ["foxglove request at 1.000 s"]
        c.publish(req, {"request": "steer left"})
        c.publish(req, {"request": "cancel"})
        assert _wait(lambda: live.stats().requests_accepted == 2)
        assert live.stats().requests_rejected == 1
        tr = machine.update(1.05, {})
        assert tr is not None and tr.to_state == "disengaged" and tr.reason == "cancelled by the driver (foxglove)"
    finally:
        c.close()
        live.stop()


def test_reconnecting_clients_get_the_channel_list_and_the_reference_path_again(live_pair):
    """Clients come and go: each connection (two at once, then one again after both left) is
    advertised every channel of the logger's table, and the reference path, logged once before any
    client connected, reaches each one that subscribes."""
    live, logger = live_pair
    logger.log_reference_path([40.0, 40.001], [-3.0, -3.001])
    topics = {t for t, _ in logger.channels}

    def session(clients: list[FoxgloveClient]) -> None:
        for c in clients:
            got = c.pump(5.0, until=lambda g: len(g.channels) == len(topics) and _by_topic(g)[ls.TOPIC_REFERENCE_PATH])
            assert {ch["topic"] for ch in got.channels.values()} == topics
            (path,) = _by_topic(got)[ls.TOPIC_REFERENCE_PATH]
            assert json.loads(json.loads(path[1])["geojson"])["features"][0]["geometry"]["type"] == "LineString"
        for c in clients:
            c.close()

    session([FoxgloveClient(live.port), FoxgloveClient(live.port)])
    session([FoxgloveClient(live.port)])
    assert _wait(lambda: live.stats().clients == 3)


def test_bad_addresses_are_one_line_errors():
    assert LiveAddress.parse("8765") == LiveAddress("127.0.0.1", 8765)
    assert LiveAddress.parse("0.0.0.0:9000") == LiveAddress("0.0.0.0", 9000)
    for bad in ("abc", "host:", "70000", ":80"):
        with pytest.raises(ValueError, match="--foxglove"):
            LiveAddress.parse(bad)


def _demo_with_live(live: FoxgloveLive, seconds: float):
    return run_virtual_demo(get_trajectory("T1"), get_setup("pid-1"), default_vehicle(), t_max_s=seconds, live=live)


@pytest.mark.realtime
@pytest.mark.slow
def test_a_client_that_never_reads_costs_the_loop_nothing():
    """Two 5 s real-time demos in this test, each with a live server: the first with no client,
    the second with a client that subscribes to every channel and then never reads (a 4 KiB
    socket receive buffer, a per-client backlog of 64 messages; whether the ~1 MB of the run fills
    the kernel's buffers on loopback, and so the SDK's backlog, depends on TCP autotuning: the drops
    are the next test's).

    - the deadline misses the host's CPU steal does not explain are no more with the stalled client
      than without it, plus one (a miss is a whole cycle late: two runs of 100 cycles on a shared
      machine may differ by one for reasons of their own, not by a stalled socket);
    - the publisher (the drive logger) dropped nothing and published as many messages as without the
      client, within 5 % (its writer never waited for the client: the SDK dropped for it);
    - a client connecting after the stalled one still gets the channel list."""
    from vehicle_io.can_codec import CanCodec

    n_channels = len(ls.channel_table(CanCodec().db, sim_truth=True))  # a demo's channels
    runs = []
    for stalled in (False, True):
        live = FoxgloveLive(ANY_PORT, backlog_per_client=64)
        stuck = None
        try:
            if stalled:
                stuck = FoxgloveClient(live.port, recv_buffer_bytes=4096)
                th = threading.Thread(target=stuck.pump, args=(20.0,),
                                      kwargs={"until": lambda g: len(g.channels) == n_channels})
                th.start()  # subscribes as the channels come, then stops reading for good
            demo = _demo_with_live(live, 5.0)
            if stalled:
                th.join(5.0)
                late = FoxgloveClient(live.port)
                assert len(stuck.got.channels) == n_channels
                assert len(late.pump(5.0, until=lambda g: len(g.channels) == n_channels).channels) == n_channels
                late.close()
        finally:
            stats = live.stop()
            if stuck is not None:
                stuck.close()
        t = demo.result.timing()
        runs.append((t["deadline_misses"] - t["deadline_misses_in_steal"], stats,
                     demo.stack.logger.status().dropped_total))
    (miss_alone, alone, dropped_alone), (miss_stalled, with_stalled, dropped_stalled) = runs
    assert miss_stalled <= miss_alone + 1
    assert dropped_alone == dropped_stalled == 0
    assert abs(with_stalled.published - alone.published) <= 0.05 * alone.published
    assert alone.slow_client_episodes == 0


@pytest.mark.realtime
def test_a_stalled_clients_drops_are_counted_and_the_others_keep_receiving():
    """In a fresh interpreter (the scenario below): the count comes from the SDK's log records,
    which pass through Python logging, whose state earlier tests of a whole-suite run change (passed
    alone, failed twice in full runs)."""
    if os.environ.get(_ISOLATED) == __name__:
        _stalled_client_scenario()
        return
    test = f"{__file__}::test_a_stalled_clients_drops_are_counted_and_the_others_keep_receiving"
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", test],
                         env={**os.environ, _ISOLATED: __name__}, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-2000:]


def _stalled_client_scenario() -> None:
    """A client subscribed to every channel that never reads (4 KiB receive buffer) and one that
    reads, while the logger publishes bursts of 1 000 cycle records of ~10 KB (10 MB each: more than
    the kernel's loopback buffers, ~4 MB at most, plus the stalled client's backlog, set to 64
    messages here), until the SDK reports that client's backlog full, at most 5 bursts (a loaded
    machine lets the SDK's sender drain longer): the slow-client episode is counted, the publisher
    dropped nothing and handed every record to the SDK at once (it never waits for a client), and
    the reading client still receives a record published after the bursts."""
    from vehicle_io.can_codec import CanCodec

    live = FoxgloveLive(ANY_PORT, backlog_per_client=64)
    logger = DriveLogger(None, dbc_path=CanCodec().dbc_path, live=(live,))
    stuck = FoxgloveClient(live.port, recv_buffer_bytes=4096)
    reader = FoxgloveClient(live.port)
    n = 1_000
    try:
        for c in (stuck, reader):
            c.pump(5.0, until=lambda g: len(g.channels) == len(logger.channels))
        assert _wait(lambda: live.stats().clients == 2)
        time.sleep(0.2)  # the subscriptions reach the server
        pad = "x" * 10_000
        for burst in range(1, 6):
            for k in range(n):
                logger.log_cycle({"t_s": k * 0.05, "pad": pad})
            assert _wait(lambda b=burst: live.stats().published >= b * n, 10.0)
            if _wait(lambda: live.stats().slow_client_episodes >= 1, 1.0):
                break
        logger.log_cycle({"t_s": -1.0})
        reader.pump(30.0, until=lambda g: any(json.loads(p)["t_s"] == -1.0
                                              for _, p in _by_topic(g)[ls.TOPIC_CYCLE][-1:]))
        assert json.loads(_by_topic(reader.got)[ls.TOPIC_CYCLE][-1][1])["t_s"] == -1.0
        assert live.stats().slow_client_episodes >= 1
        assert logger.status().dropped_total == 0
    finally:
        stuck.close()
        reader.close()
        logger.close()
        live.stop()


def test_the_shipped_layout_shows_channels_and_fields_the_live_view_has():
    """docs/foxglove/latctl.json (Foxglove's exported layout format: configById + the panel tree):
    every panel of the tree is configured and every configured panel is placed; the map follows
    the GNSS fix and draws the reference path; each plotted ``topic.field`` is a field of that
    channel's schema in a demo's channel table (a renamed cycle field fails here); the Log panel
    shows /log; and the plots cover what issue #16 lists."""
    from pathlib import Path

    from vehicle_io.can_codec import CanCodec

    doc = json.loads((Path(__file__).resolve().parents[2] / "docs" / "foxglove" / "latctl.json").read_text())
    cfg = doc["configById"]

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(doc["layout"])) == sorted(cfg)
    schemas = dict(ls.channel_table(CanCodec().db, sim_truth=True))
    kinds = {pid.split("!")[0] for pid in cfg}
    assert kinds == {"map", "Plot", "RosOut"}
    (map_cfg,) = [c for pid, c in cfg.items() if pid.startswith("map!")]
    assert schemas[map_cfg["followTopic"]]["title"] == "foxglove.LocationFix"
    assert schemas[ls.TOPIC_REFERENCE_PATH]["title"] == "foxglove.GeoJSON"
    assert ls.TOPIC_REFERENCE_PATH not in map_cfg["disabledTopics"]
    plotted = []
    for pid, c in cfg.items():
        if pid.startswith("Plot!"):
            for p in c["paths"]:
                topic, field = p["value"].rsplit(".", 1)
                assert field in schemas[topic]["properties"], p["value"]
                plotted.append(p["value"])
        elif pid.startswith("RosOut!"):
            assert schemas[c["topicToRender"]]["title"] == "foxglove.Log"
    cycle = {v.split(".", 1)[1] for v in plotted if v.startswith(ls.TOPIC_CYCLE + ".")}
    assert {"e_y_cog_m", "e_psi_rad", "sw_angle_cmd_rad", "sw_angle_meas_rad", "u_ff", "u_fb", "v_mps",
            "compute_ms"} <= cycle


@pytest.mark.realtime
def test_simulate_streams_a_lockstep_run_at_the_playback_rate():
    """``stream_sim_run`` (``latctl simulate --foxglove``) on a 12 s lockstep run of T1 at 24x,
    started once the client has subscribed: the client receives every /control/cycle record of the
    run (the values of the result's at its 20 Hz steps) and /pose, valid under their schemas; the
    stream takes at least the run's duration over the rate (pacing never runs ahead) and at most
    1.5 s more (a loaded machine); the lockstep run itself is not timed."""
    import numpy as np

    from sim.closed_loop import simulate
    from sim.sim_log import stream_sim_run

    traj, setup, vehicle = get_trajectory("T1"), get_setup("pid-1"), default_vehicle()
    res = simulate(traj, setup, vehicle=vehicle, t_max_s=12.0)
    steps = np.flatnonzero(res.active[:, 0])
    live = FoxgloveLive(ANY_PORT)
    c = FoxgloveClient(live.port)
    th = threading.Thread(target=c.pump, args=(15.0,), kwargs={"until": lambda g: len(
        _by_topic(g).get(ls.TOPIC_CYCLE, [])) >= len(steps)})
    th.start()
    started = []
    try:
        stream_sim_run((live,), res, traj, setup, vehicle, rate=24.0,
                       ready=lambda: started.append((live.wait_for_subscriber(timeout_s=10.0), time.monotonic())))
        elapsed = time.monotonic() - started[0][1]
        th.join(10.0)
    finally:
        c.close()
        live.stop()
    duration = float(res.t_s[steps[-1]] - res.t_s[steps[0]])
    assert duration / 24.0 <= elapsed <= duration / 24.0 + 1.5
    by_topic = _by_topic(c.got)
    schemas = {ch["topic"]: _validator(ch["schema"]) for ch in c.got.channels.values()}
    cycles = [json.loads(p) for _, p in by_topic[ls.TOPIC_CYCLE]]
    assert started[0][0] and len(cycles) == len(steps)
    for m in cycles:
        schemas[ls.TOPIC_CYCLE].validate(m)
    k = {round(float(t) * 20): j for j, t in zip(steps, res.t_s[steps], strict=True)}
    for m in cycles:
        j = k[round(m["t_s"] * 20)]
        assert m["e_y_cog_m"] == float(res.e_y_cog_m[j, 0]) and m["u_fb"] == float(res.u_fb[j, 0])
    assert by_topic[ls.TOPIC_POSE]
