"""Authenticated STEER_CMD (vehicle_io/secoc.py, dbc/README.md "Authenticated commands"): the CMAC
against RFC 4493, the truncation and byte layout against the README's worked example and a by-hand
assembly of the data to authenticate, the receiver's freshness reconstruction (wraparound, replay,
window), the key file, and the simulated EPS with a key on virtual time (sim.sim_node with a scripted
stack, the helpers of tests/sim/test_faults.py).

References are independent of the code under test: RFC 4493's published vectors, the README's
example (the contract another implementation checks itself against), the DBC codec decoding frames.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest

from sim.steering_ecu import SteerMode
from tests.sim.test_faults import CODEC, commands, run_node
from vehicle_io.checksum import frame_checksum
from vehicle_io.secoc import (
    DEFAULT_WINDOW,
    FV_MAX,
    SecOcReceiver,
    SecOcSender,
    SecuredLayout,
    aes_cmac,
    load_key,
    write_key,
)

ROOT = Path(__file__).resolve().parents[2]
RFC_KEY = bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c")
OTHER_KEY = bytes.fromhex("000102030405060708090a0b0c0d0e0f")
LAYOUT = SecuredLayout.from_codec(CODEC)
STEER_ID = CODEC.spec("STEER_CMD").frame_id
_M = bytes.fromhex("6bc1bee22e409f96e93d7e117393172aae2d8a571e03ac9c9eb76fac45af8e51"
                   "30c81c46a35ce411e5fbc1191a0a52eff69f2445df4f9b17ad2b417be66c3710")


@pytest.mark.parametrize("n, mac", [
    (0, "bb1d6929e95937287fa37d129b756746"), (16, "070a16b46b4d4144f79bdd9dd04a287c"),
    (40, "dfa66747de9ae63030ca32611497c827"), (64, "51f0bebf7e3b9d92fc49741779363cfe")])
def test_aes_cmac_matches_the_rfc4493_test_vectors(n, mac):
    assert aes_cmac(RFC_KEY, _M[:n]).hex() == mac


def _frame(angle=0.321, enable=1, counter=5) -> can.Message:
    return CODEC.encode("STEER_CMD", {"ANGLE_REQ_RAD": angle, "ENABLE": enable}, counter)


def test_the_layout_comes_from_the_dbc_free_bytes():
    assert (LAYOUT.freshness_byte, LAYOUT.mac_bytes, LAYOUT.checksum_byte) == (2, (3, 4, 5), 7)
    assert LAYOUT.authentic_bytes == (0, 1, 6)  # angle, then ENABLE + reserved bits + COUNTER


def test_the_readme_worked_example():
    """dbc/README.md: STEER_CMD 0.321 rad, ENABLE 1, COUNTER 5, FV 0x105 under the RFC 4493 key."""
    plain = _frame()
    assert plain.data.hex(" ") == "41 01 00 00 00 00 51 25"  # FRESHNESS and MAC 0 without a key
    data = bytes.fromhex("0100 410151 00000105")
    assert aes_cmac(RFC_KEY, data).hex(" ") == "f8 d1 7c 8b 4f 16 a6 e0 db de ff 5d 29 2f bb 30"
    msg = SecOcSender(RFC_KEY, LAYOUT, first_fv=0x105).protect(plain)
    assert msg.data.hex(" ") == "41 01 05 f8 d1 7c 51 c3"


def test_the_mac_is_the_truncated_cmac_of_id_authentic_bytes_and_full_freshness():
    """Assembled by hand from the README's rule, for frames of any content and FV (both byte orders big-endian)."""
    rng = np.random.default_rng(3)
    sender = SecOcSender(OTHER_KEY, LAYOUT, first_fv=0xFFFF_FF00)
    for _ in range(50):
        plain = _frame(float(rng.uniform(-9, 9)), int(rng.integers(0, 2)), int(rng.integers(0, 16)))
        fv = sender.next_fv
        msg = sender.protect(plain)
        d = bytes(msg.data)
        want = aes_cmac(OTHER_KEY, bytes((0x01, 0x00)) + d[0:2] + d[6:7] + fv.to_bytes(4, "big"))[:3]
        assert d[3:6] == want and d[2] == fv & 0xFF
        assert d[7] == frame_checksum(STEER_ID, d, 7)
        # Only FRESHNESS, MAC and CHECKSUM changed: the values the safety gate judged are the ones sent.
        assert d[0:2] == plain.data[0:2] and d[6] == plain.data[6]
        dec, dec0 = CODEC.decode(msg), CODEC.decode(plain)
        assert dec.valid and dec.counter == dec0.counter
        assert dec0.signals["FRESHNESS"] == dec0.signals["MAC"] == 0
        assert {**dec.signals, "FRESHNESS": 0, "MAC": 0} == dec0.signals
        assert dec.signals["MAC"] == int.from_bytes(want, "little")
    assert sender.next_fv == 0xFFFF_FF00 + 50


def test_the_sender_refuses_other_frames_and_an_exhausted_freshness():
    sender = SecOcSender(RFC_KEY, LAYOUT, first_fv=FV_MAX)
    with pytest.raises(ValueError, match="not a STEER_CMD"):
        sender.protect(CODEC.encode("ACCEL_CMD", {"ACCEL_REQ_MPS2": 0.0, "ENABLE": 0}, 0))
    sender.protect(_frame())
    with pytest.raises(ValueError, match="exhausted"):
        sender.protect(_frame())
    with pytest.raises(ValueError, match="16 bytes"):
        SecOcSender(RFC_KEY[:15], LAYOUT)


def _stream(first_fv: int, n: int, key: bytes = RFC_KEY) -> list[can.Message]:
    s = SecOcSender(key, LAYOUT, first_fv=first_fv)
    return [s.protect(_frame(0.001 * i, 1, i)) for i in range(n)]


def test_freshness_reconstruction_across_the_wraparound_of_the_low_byte():
    """FV 250..779: the carried byte wraps twice; the receiver follows every frame exactly."""
    rx = SecOcReceiver(RFC_KEY, LAYOUT, last_fv=249)
    for i, msg in enumerate(_stream(250, 530)):
        assert rx.verify(msg) is None and rx.last_fv == 250 + i
    assert rx.accepted == 530 and not rx.rejections


def test_the_first_frames_from_the_start_are_accepted_and_a_wrong_key_never():
    rx = SecOcReceiver(RFC_KEY, LAYOUT)
    assert rx.last_fv == 0
    frames = _stream(1, 20)
    assert all(rx.verify(m) is None for m in frames) and rx.last_fv == 20
    forged = SecOcReceiver(RFC_KEY, LAYOUT)
    assert [forged.verify(m) for m in _stream(1, 20, OTHER_KEY)] == ["mac"] * 20 and forged.last_fv == 0


def test_replays_are_rejected_as_freshness_and_a_tampered_frame_as_mac():
    frames = _stream(1, 300)
    rx = SecOcReceiver(RFC_KEY, LAYOUT)
    for m in frames[:100]:
        assert rx.verify(m) is None
    assert rx.verify(frames[99]) == "freshness"  # the same frame again
    assert rx.verify(frames[10]) == "freshness"  # an earlier one (its FV is below the last accepted)
    assert rx.last_fv == 100
    for i in (0, 1, 2, 3, 6):  # any bit of an authentic byte, of FRESHNESS or of the MAC
        d = bytearray(frames[100].data)
        d[i] ^= 0x10
        d[7] = frame_checksum(STEER_ID, d, 7)  # a forger fixes the CRC: it is not keyed
        assert rx.verify(can.Message(arbitration_id=STEER_ID, is_extended_id=False, data=bytes(d))) == "mac"
    assert rx.verify(can.Message(arbitration_id=STEER_ID, is_extended_id=False, data=bytes(7))) == "mac"
    assert rx.last_fv == 100 and rx.verify(frames[100]) is None  # nothing rejected moved the freshness
    assert rx.rejections == {"freshness": 2, "mac": 6}


def test_the_window_lost_frames_up_to_it_are_bridged_beyond_it_not():
    """The default window (256) is the carried byte's range: one candidate. A gap of 255 lost frames
    (FV +256) is accepted; 256 lost (+257) reads as +1 and fails the MAC; a wider window bridges it
    with a second candidate; a narrower one refuses a jump beyond it without a CMAC (freshness)."""
    frames = _stream(1, 600)
    assert DEFAULT_WINDOW == 256
    rx = SecOcReceiver(RFC_KEY, LAYOUT)
    assert rx.verify(frames[0]) is None and rx.verify(frames[256]) is None and rx.last_fv == 257
    assert rx.verify(frames[257 + 256]) == "mac" and rx.last_fv == 257  # FV 514 read as 258
    wide = SecOcReceiver(RFC_KEY, LAYOUT, window=512, last_fv=257)
    assert wide.candidates(frames[257 + 256].data[2]) == range(258, 515, 256)
    assert wide.verify(frames[257 + 256]) is None and wide.last_fv == 514
    narrow = SecOcReceiver(RFC_KEY, LAYOUT, window=16, last_fv=1)
    assert narrow.verify(frames[17]) == "freshness" and narrow.verify(frames[16]) is None  # FV 18: +17; 17: +16


# --- key files -------------------------------------------------------------------------------------------


def test_key_files_load_and_bad_ones_are_one_line_errors(tmp_path):
    good = tmp_path / "k.hex"
    key = write_key(good)
    assert (good.stat().st_mode & 0o777) == 0o600 and load_key(good) == key and len(key) == 16
    cases = {"missing": (tmp_path / "none.hex", "no such file"),
             "short": ("0011" * 7 + "00\n", "32 hex characters"), "not hex": ("zz" * 16, "non-hex"),
             "world-readable": (RFC_KEY.hex(), "readable or writable by others")}
    for name, (content, words) in cases.items():
        path = content if isinstance(content, Path) else tmp_path / f"{name}.hex"
        if not isinstance(content, Path):
            path.write_text(content)
            path.chmod(0o644 if name == "world-readable" else 0o600)
        with pytest.raises(ValueError, match=words) as exc:
            load_key(path)
        assert "\n" not in str(exc.value), name
    with pytest.raises(ValueError, match="not a regular file"):
        load_key(tmp_path)


def test_steer_key_errors_on_the_command_line(tmp_path):
    bad = tmp_path / "bad.hex"
    bad.write_text(RFC_KEY.hex())
    bad.chmod(0o604)
    cases = [(["demo", "--no-log", "--steer-key", str(tmp_path / "none")], "no such file"),
             (["sim", "-i", "virtual", "-c", "x", "--steer-key", str(bad)], "readable or writable by others"),
             (["drive", "-i", "virtual", "-c", "x", "--gnss", "/dev/null", "--no-log", "--steer-key", str(bad)],
              "readable or writable by others")]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    procs = [subprocess.Popen([sys.executable, "-m", "latctl.cli", *argv], cwd=tmp_path, env=env, text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE) for argv, _ in cases]
    for p, (argv, words) in zip(procs, cases, strict=True):
        out, err = p.communicate(timeout=120)
        lines = err.strip().splitlines()
        assert p.returncode != 0 and len(lines) == 1 and words in lines[0] and "Traceback" not in err, (argv, err)


# --- the simulated EPS with a key (virtual time) ------------------------------------------------------------


def _keyed(script, key: bytes = RFC_KEY) -> list[tuple[float, can.Message]]:
    """The scripted stack's STEER_CMD frames authenticated with ``key`` (FV 1, 2, ...)."""
    s = SecOcSender(key, LAYOUT)
    return [(t, s.protect(m) if m.arbitration_id == STEER_ID else m) for t, m in script]


def test_a_clean_keyed_stream_is_accepted_frame_by_frame():
    script = _keyed(commands(t1=3.0))
    node, _, _ = run_node([], noise=False, duration=3.0, script=script, steer_key=RFC_KEY)
    v = node.eps.verifier
    n = sum(m.arbitration_id == STEER_ID for _, m in script)
    assert v.accepted == n == v.last_fv and not node.eps.auth_rejections
    assert node.truth().steer_mode[-50] == SteerMode.ACTIVE


def test_without_the_key_the_eps_never_takes_a_frame():
    script = _keyed(commands(t1=2.0), OTHER_KEY)
    node, _, _ = run_node([], noise=False, duration=2.0, script=script, steer_key=RFC_KEY)
    n = sum(m.arbitration_id == STEER_ID for _, m in script)
    assert node.eps.auth_rejections == {"mac": n} and n > 30 and node.eps.verifier.accepted == 0
    assert np.all(node.truth().steer_mode == SteerMode.MANUAL) and node.eps.commands_used == 0


@pytest.fixture(scope="module")
def keyed_hijack():
    """The stack steering straight (ENABLE=1) to 4 s; a second sender from 1 s for 2 s (200 frames)."""
    node, bus, _ = run_node(["steer_hijack:angle=3,rate=2@1s+2s"], noise=False, duration=4.0,
                            script=_keyed(commands(t1=4.0)), steer_key=RFC_KEY)
    return node, bus


def test_the_eps_rejects_every_foreign_frame_and_follows_only_the_stack(keyed_hijack):
    """With the key the other sender's frames never reach the stream check or the receiver: no
    conflict, no fault; the EPS stays ACTIVE on the stack's requests (0 rad) throughout."""
    node, _ = keyed_hijack
    eps = node.eps
    assert node.faults.hijack_sent == 200 and eps.auth_rejections == {"mac": 200}
    n = sum(m.arbitration_id == STEER_ID for _, m in _keyed(commands(t1=4.0)))
    assert eps.verifier.accepted == eps.verifier.last_fv == n  # every stack frame, in order
    assert eps.stream_conflicts == 0 and eps.stream_faults == 0 and not node.store.rejected_counts().get("STEER_CMD")
    tr = node.truth()
    on = tr.t_s >= 0.2
    assert np.all(tr.steer_mode[on] == SteerMode.ACTIVE) and np.all(tr.sw_ref_rad[on] == 0.0)


def test_the_foreign_frames_continue_counter_and_freshness_but_not_the_mac(keyed_hijack):
    """The strongest forger without the key: counter and FRESHNESS continue the stack's, the CRC is
    right, so only the MAC tells (a receiver one frame behind the stack rejects it as a forgery)."""
    node, bus = keyed_hijack
    frames = [(t, m) for t, m in bus.of("STEER_CMD")]
    assert len(frames) == 200 and all(CODEC.decode(m).valid for _, m in frames)
    stack = {round(t, 6): m for t, m in _keyed(commands(t1=4.0)) if m.arbitration_id == STEER_ID}
    first_t, first = frames[0]
    prev = max(t for t in stack if t <= first_t + 1e-9)  # the stack's frame taken before it
    ref = stack[prev]
    assert first.data[2] == (ref.data[2] + 1) % 256 and (first.data[6] >> 4) == ((ref.data[6] >> 4) + 1) % 16
    rx = SecOcReceiver(RFC_KEY, LAYOUT, last_fv=ref.data[2])
    assert rx.verify(first) == "mac"


def test_replayed_frames_do_not_keep_the_stream_alive():
    """The stack stops at 2 s; a node replaying its frames of 1..2 s from then on is refused as
    freshness, so the EPS times out to MANUAL 200 ms (the command timeout) after the last real frame."""
    script = _keyed(commands(t1=2.0))
    steer = [(t, m) for t, m in script if m.arbitration_id == STEER_ID and 1.0 <= t < 2.0]
    replay = [(t + 1.0, m) for t, m in steer]
    node, _, _ = run_node([], noise=False, duration=3.5, script=script + replay, steer_key=RFC_KEY)
    assert node.eps.auth_rejections == {"freshness": len(replay)} and len(replay) == 20
    tr = node.truth()
    last = max(t for t, m in script if m.arbitration_id == STEER_ID)
    t_manual = tr.t_s[(tr.t_s > last) & (tr.steer_mode == SteerMode.MANUAL)][0]
    assert last + 0.2 < t_manual <= last + 0.2 + 0.02  # the next ticks after the timeout
    assert np.all(tr.steer_mode[tr.t_s >= t_manual] == SteerMode.MANUAL)


def test_sim_with_a_key_reports_the_eps_verdicts(tmp_path):
    """``latctl sim --steer-key`` with no stack on the bus: nothing accepted, nothing rejected."""
    key = tmp_path / "k.hex"
    write_key(key, RFC_KEY)
    out = subprocess.run([sys.executable, "-m", "latctl.cli", "sim", "-i", "virtual", "-c", f"secoc-{os.getpid()}",
                          "--max-time", "0.3", "--steer-key", str(key)], cwd=tmp_path, capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "STEER_CMD authentication: 0 accepted, rejected mac 0, freshness 0" in out.stdout
