"""The HIL link against the DCPLib peers of ../shared/interop/dcp.

- DCPLib's master (``xmaster``) reads the slave description that
  ``bench hil plant --describe`` writes and drives ``bench hil plant`` and
  ``bench hil rig`` through the whole state machine;
- ``bench hil controller`` runs a session against DCPLib's slave (``xslave``,
  serving the same description) without its lenient ``--default-scope``, also
  when the description's data port is not the control port (the master takes
  the data port from the description);
- ``probe.py``'s malformed and out-of-state PDUs get from ``bench hil plant``
  the answers DCPLib's slave gives (both are probed, the answers compared).

The peers are located with tests/interop.py: missing peers fail the test
where ../shared/interop is present (CI builds them), they do not skip it.
Loopback only; one 10 s run at 500 Hz, the others 1-2 s.
"""
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from interop import tool
from test_dcp_slave import SlaveProcess, _env

pytestmark = [pytest.mark.hil, pytest.mark.interop, pytest.mark.fmu]

ROOT = Path(__file__).resolve().parent.parent
FMU_DIR = ROOT / "build" / "fmus"


@pytest.fixture(autouse=True)
def _fmus():
    if not (FMU_DIR / "HydraulicPlant.fmu").is_file():
        pytest.fail("FMUs not built (conftest builds them): python build_fmus.py")


def _free_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _xmaster(sd, *args, seconds=1.0, timeout=90):
    p = subprocess.run([str(tool("xmaster")), "--sd", str(sd), "--port", str(_free_port()),
                        "--seconds", str(seconds), *args], capture_output=True, text=True,
                       timeout=timeout)
    return p.stdout + p.stderr


def _steps(out):
    """[(what, seq, result)] of the xmaster's control transactions."""
    return re.findall(r"\[xmaster\] (\S.*?)\s+seq=(\d+) -> (RSP_ack|RSP_nack error=0x[0-9A-F]+|"
                      r"NO RESPONSE)", out)


class XSlave:
    """DCPLib's slave serving ``sd`` (a description with its port) in a subprocess."""

    def __init__(self, sd, port, *args):
        self.log = Path(sd).with_suffix(".xslave.log")
        self.f = open(self.log, "w")
        self.proc = subprocess.Popen([str(tool("xslave")), str(sd), str(port), *args],
                                     stdout=self.f, stderr=subprocess.STDOUT)
        time.sleep(0.5)

    def close(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.f.close()
        return self.log.read_text(errors="replace")


def _description_on(tmp_path, port, role="plant"):
    """The description ``bench hil ROLE --describe`` writes for a slave on ``port``."""
    sd = tmp_path / f"{role}_{port}.xml"
    p = subprocess.run([sys.executable, "-m", "bench", "hil", role, "--bind",
                        f"127.0.0.1:{port}", "--describe", str(sd), "--idle", "0.01"],
                       cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and sd.is_file(), p.stderr
    return sd


@pytest.mark.slow
def test_dcplib_master_runs_the_plant_10_s_at_500_hz(tmp_path):
    """From the slave's own description, with CFG_scope: register ... run ...
    deregister, every PDU ACKed, back in ALIVE, DAT ids 0, 1, 2, ... without a
    repeat or a gap, and every running sample of 10 s at 500 Hz delivered."""
    s = SlaveProcess(tmp_path, "--record-steps")
    try:
        out = _xmaster(s.sd, "--scope", seconds=10.0)
        rep = s.reports(1)[-1]
    finally:
        s.close()
    assert "DCPLib read slave description" in out, out[:2000]
    steps = _steps(out)
    assert len(steps) == 22 and all(r == "RSP_ack" for _, _, r in steps), steps
    assert "slave state now ALIVE (as expected)" in out
    assert "expected " not in out  # every state reached as expected
    assert "DCPLib sequence anomalies 0, control gaps 0" in out
    m = re.search(r"DAT seq ids: first (\d+), last (\d+), repeats (\d+), backwards (\d+), "
                  r"gaps (\d+)", out)
    first, last, repeats, back, gaps = map(int, m.groups())
    assert (first, repeats, back, gaps) == (0, 0, 0, 0)
    n_dat = int(re.search(r"DATs received (\d+)", out).group(1))
    assert n_dat == last + 1 == rep["outputs_sent"]["2"]  # every sample sent was received
    # the initial sample, y_k before each step k, and y_n of the step STC_stop interrupted
    assert rep["steps"] >= 4500 and n_dat == rep["steps"] + 2
    assert rep["ended"] == "deregistered" and rep["nacks"] == 0
    c = rep["commands"]
    assert c["lost"] == 0 and c["duplicates"] == 0 and c["malformed"] == 0 and c["reordered"] == 0
    u_sent = int(re.search(r"(\d+) u sent", out).group(1))
    assert c["received"] >= u_sent - 2   # all but those in flight at STC_stop


def test_dcplib_master_runs_the_rig_with_effects(tmp_path):
    """``bench hil rig --effects``: the emulator's effects, set on the command line
    as for ``bench record``, served to DCPLib's master."""
    s = SlaveProcess(tmp_path, "--effects", "valve_dynamics=fn=60,leakage", role="rig")
    try:
        out = _xmaster(s.sd, "--scope", seconds=1.0)
        rep = s.reports(1)[-1]
    finally:
        s.close()
    assert "name=HydraulicRig" in out and "slave state now ALIVE (as expected)" in out
    assert all(r == "RSP_ack" for _, _, r in _steps(out))
    assert "'valve_dynamics': {'fn': 60.0" in s.log and rep["ended"] == "deregistered"


def test_rig_effects_become_rig_fmu_parameters():
    """The FMU parameters of an --effects string are the emulator's plant vector
    (bench.emulator.apply_effects), the rig values the master set included."""
    from bench.emulator import parse_effects
    from bench.hil.plant_slave import apply_rig_effects, open_plant_model
    model = open_plant_model("rig", FMU_DIR, effects=parse_effects(
        "valve_dynamics=fn=60,parameter_error=c_scale=0.7,sensor_delay=samples=2"))
    master = {"c1": 2.0e-8, "mass": 100.0}
    p = apply_rig_effects(model.effects, master, model)
    assert p["spool_fn"] == 60.0 and p["delay"] == 2
    assert p["c1"] == pytest.approx(1.4e-8) and p["mass"] == 100.0


def test_cfg_clear_numbering_as_dcplib(tmp_path):
    """xmaster --scope --clear against the strict slaves (no --default-scope): after
    the ACK of CFG_clear DCPLib's master numbers from the register's id + 1 and sends
    CFG_scope again (a clear wipes the scopes), so every PDU of the session is ACKed,
    0 NACKs, by DCPLib's slave and by ours alike: the transcripts agree."""
    port = _free_port()
    sd = _description_on(tmp_path, port)
    x = XSlave(sd, port)
    try:
        ref = _xmaster(sd, "--scope", "--clear", seconds=0.5)
    finally:
        x.close()
    s = SlaveProcess(tmp_path)
    try:
        ours = _xmaster(s.sd, "--scope", "--clear", seconds=0.5)
        rep = s.reports(1)[-1]
    finally:
        s.close()
    steps = _steps(ours)
    assert steps == _steps(ref)
    names = [w for w, _, _ in steps]
    after = steps[names.index("CFG_clear") + 1:]
    assert after[0] == ("CFG_scope(1, Init_Run_NRT)", "1", "RSP_ack")
    assert [w for w, _, _ in after[:3]] == ["CFG_scope(1, Init_Run_NRT)",
                                            "CFG_scope(2, Init_Run_NRT)", "CFG_time_res"]
    nacks = [st for st in steps if st[2] != "RSP_ack"]
    assert nacks == [] and "STC_prepare" in names and "STC_deregister" in names, steps
    assert "slave state now ALIVE (as expected)" in ours and "expected " not in \
        ours.replace("(as expected)", "")
    assert rep["nacks"] == 0 and rep["ended"] == "deregistered"


def test_dcplib_master_with_clear_against_the_lenient_scope(tmp_path):
    """xmaster --clear (no CFG_scope after CFG_clear) against ``bench hil rig
    --default-scope`` (the lenient switch DCPLib's xslave also has): the whole
    state machine, every PDU ACKed, back in ALIVE, no sequence anomaly."""
    s = SlaveProcess(tmp_path, "--default-scope", role="rig")
    try:
        out = _xmaster(s.sd, "--clear", seconds=1.0)
        rep = s.reports(1)[-1]
    finally:
        s.close()
    steps = _steps(out)
    assert [w for w, _, _ in steps][:2] == ["STC_register", "CFG_time_res (before CFG_clear)"]
    assert all(r == "RSP_ack" for _, _, r in steps), steps
    assert "slave state now ALIVE (as expected)" in out
    assert "DCPLib sequence anomalies 0, control gaps 0" in out
    assert re.search(r"repeats 0, backwards 0, gaps 0", out)
    assert rep["ended"] == "deregistered" and rep["nacks"] == 0 and rep["steps"] > 200


def _controller_against_xslave(sd, port, out):
    """``bench hil controller`` (1 s, --slave-description sd) against DCPLib's slave
    serving ``sd`` on ``port``; (the controller's CompletedProcess, the slave's log)."""
    x = XSlave(sd, port)
    try:
        p = subprocess.run([sys.executable, "-m", "bench", "hil", "controller", "--plant",
                            f"127.0.0.1:{port}", "--slave-description", str(sd), "--duration",
                            "1", "--out", str(out)], cwd=ROOT, env=_env(),
                           capture_output=True, text=True, timeout=120)
    finally:
        log = x.close()
    return p, log


def test_controller_runs_a_session_against_dcplib_slave(tmp_path):
    """``bench hil controller`` against DCPLib's slave, without --default-scope:
    every PDU ACKed, the whole run, back to ALIVE."""
    port = _free_port()
    sd = _description_on(tmp_path, port)
    p, log = _controller_against_xslave(sd, port, tmp_path / "out")
    assert p.returncode == 0, p.stderr + log[-3000:]
    assert "RSP_nack" not in log
    assert "state_id=ALIVE" in log.split("STC_deregister")[-1]
    rows = (tmp_path / "out" / "trace.csv").read_text().splitlines()
    assert sum(1 for r in rows if r and not r.startswith("#")) == 1 + 501  # header + 1 s


@pytest.mark.slow
def test_probe_gets_the_answers_dcplib_gives(tmp_path):
    """probe.py against DCPLib's slave and against ours (the same description):
    the same answers, byte for byte, as long as DCPLib's slave answers (it aborts
    on the probe's CFG_output after CFG_steps 2, a DCPLib logging bug); after
    that, the answers DCPLib's code gives (AbstractDcpManagerSlave::checkForError)."""
    port_x = _free_port()
    sd = _description_on(tmp_path, port_x)
    uuid = re.search(r'uuid="([^"]+)"', sd.read_text()).group(1)
    s = SlaveProcess(tmp_path)
    x = XSlave(sd, port_x)
    try:
        probes = [subprocess.Popen([sys.executable, str(tool("probe")), str(port), uuid],
                                   stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
                  for port in (port_x, s.addr[1])]
        ref, ours = (p.communicate(timeout=120)[0] for p in probes)
    finally:
        x.close()
        s.close()

    def answers(text):
        out, cur = [], None
        for line in text.splitlines():
            if line.startswith("--> "):
                cur = line.split(": [")[0][4:]
            elif line.strip().startswith("<- ") and cur:
                out.append((cur, line.strip()))
        return out
    a_ref, a_ours = answers(ref), answers(ours)
    cut = next(i for i, (w, _) in enumerate(a_ref) if w.startswith("CFG_output data 2"))
    assert a_ref[cut][1] == "<- (no response)"  # DCPLib's slave died there
    assert a_ours[:cut] == a_ref[:cut]
    rest = [(w, re.sub(r"\s+\[.*\]$", "", a)) for w, a in a_ours[cut:]]
    assert rest == [
        ("CFG_output data 2 pos 0 vr 1 (x) seq 109",
         "<- RSP_nack resp_seq=109 sender=1 exp_seq=110 error=0x200E INVALID_STEPS"),
        ("CFG_steps 1 data 2 seq 110", "<- RSP_ack resp_seq=110 sender=1"),
        ("CFG_target_network_information data 2 -> probe seq 111",
         "<- RSP_ack resp_seq=111 sender=1"),
        ("STC_prepare (no inputs configured) seq 112",   # data id 1 (input) has no source
         "<- RSP_nack resp_seq=112 sender=1 exp_seq=113 error=0x3004 ?"),
        ("repeat of seq 112 with a different PDU (CFG_clear)",
         "<- RSP_nack resp_seq=112 sender=1 exp_seq=113 error=0x2013 INVALID_SEQUENCE_ID"),
        ("INF_state after 3 s of master silence, seq 113",   # no heartbeat declared
         "<- RSP_state_ack resp_seq=113 sender=1 state=0x01"),
        ("CFG_clear seq 113",
         "<- RSP_nack resp_seq=113 sender=1 exp_seq=114 error=0x2013 INVALID_SEQUENCE_ID"),
        ("STC_deregister seq 114", "<- RSP_ack resp_seq=114 sender=1"),
        ("STC_deregister seq 114", "<- NTF_state_changed sender=1 state=0x00"),
    ]


def _with_data_ports(sd, out, ports_xml):
    """``sd`` with its DAT_input_output ports replaced by ``ports_xml``."""
    text = Path(sd).read_text()
    new, n = re.subn(r'<AvailablePort port="\d+" */>', ports_xml, text)
    assert n == 1, text
    out.write_text(new)
    return out


@pytest.mark.parametrize("kind", ["AvailablePort", "AvailablePortRange"])
def test_controller_takes_the_data_port_from_the_slave_description(tmp_path, kind):
    """DCPLib's strict slave listens for control on one port while its description
    declares another for data: the master configures the command data id on that
    port (CFG_source_network_information), sends its samples there, says so, and
    the whole session is ACKed; the slave steps on the commands it received."""
    port, data = _free_port(), _free_port()
    while data == port:
        data = _free_port()
    ports_xml = (f'<AvailablePort port="{data}" />' if kind == "AvailablePort"
                 else f'<AvailablePortRange from="{data}" to="{data}" />')
    sd = _with_data_ports(_description_on(tmp_path, port), tmp_path / "split.xml", ports_xml)
    p, log = _controller_against_xslave(sd, port, tmp_path / "out")
    assert p.returncode == 0, p.stderr + log[-3000:]
    assert f"data ports: commands to 127.0.0.1:{data} (the first " in p.stderr, p.stderr
    assert f"control 127.0.0.1:{port}" in p.stderr
    assert "RSP_nack" not in log and "INVALID_NETWORK_INFORMATION" not in log
    # CFG_source_network_information (type 0x26; seq, receiver, data id 1, UDP_IPv4,
    # then the port, little-endian) names the data port
    cfg = re.search(r"\[xslave\] rx \(13 B\): 26 (?:[0-9A-F]{2} ){3}01 00 00 ([0-9A-F]{2}) "
                    r"([0-9A-F]{2})", log)
    assert cfg and int(cfg.group(2) + cfg.group(1), 16) == data, log[:3000]
    # the commands arrived there: DAT_input_output received, the slave stepped on u != 0
    assert re.search(r"\[xslave\] rx \(13 B\): F0 ", log)
    us = [float(u) for u in re.findall(r"\[xslave\] step \d+ u=(\S+)", log)]
    assert len(us) >= 2 and any(u != 0.0 for u in us[1:]), us
    assert "state_id=ALIVE" in log.split("STC_deregister")[-1]
