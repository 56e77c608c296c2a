"""The data ports of a DCP slave description (bench/hil/dcp/description.py) and the
master's choice of where the commands go (bench.hil.controller_master.data_address).

A slave binds the port that CFG_source_network_information names and accepts
only one its description lists for DAT_input_output (AvailablePort or
AvailablePortRange; DCPLib's slave answers INVALID_NETWORK_INFORMATION
otherwise).  Against DCPLib's slave: tests/test_dcp_interop.py.
"""
import uuid

import pytest

from bench.hil import dcp
from bench.hil.controller_master import data_address

PLANT = ("127.0.0.1", 48201)


def _xml(ports="", host=None):
    dio = f' host="{host}"' if host is not None else ""
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<dcpSlaveDescription dcpMajorVersion="1" dcpMinorVersion="0" dcpSlaveName="S"
    uuid="{uuid.uuid4()}" variableNamingConvention="flat">
  <OpMode><SoftRealTime/></OpMode>
  <TimeRes><Resolution numerator="1" denominator="500" fixed="true"/></TimeRes>
  <TransportProtocols><UDP_IPv4 maxPduSize="65507">
    <Control host="127.0.0.1" port="48201"/>
    <DAT_input_output{dio}>{ports}</DAT_input_output>
  </UDP_IPv4></TransportProtocols>
  <Variables/>
</dcpSlaveDescription>"""


def test_ports_and_ranges_are_read():
    d = dcp.parse_slave_description(_xml('<AvailablePort port="48151"/><AvailablePort port="48152"/>'
                                         '<AvailablePortRange from="50000" to="50010"/>',
                                         host="10.0.0.2"))
    assert (d.host, d.port) == PLANT
    assert d.data_ports == [48151, 48152] and d.data_port_ranges == [(50000, 50010)]
    assert d.data_host == "10.0.0.2"
    assert d.accepts_data_port(48152) and d.accepts_data_port(50000) and d.accepts_data_port(50010)
    assert not d.accepts_data_port(48201) and not d.accepts_data_port(50011)


def test_a_reversed_range_is_an_error():
    with pytest.raises(ValueError, match=r"not a valid DCP slave description \(AvailablePortRange "
                                         r"from > to: \[\(50010, 50000\)\]\)"):
        dcp.parse_slave_description(_xml('<AvailablePortRange from="50010" to="50000"/>'))


@pytest.mark.parametrize("ports, host, want, why", [
    ('<AvailablePort port="48151"/>', None, ("127.0.0.1", 48151), "the first AvailablePort"),
    ('<AvailablePort port="48151"/><AvailablePort port="48201"/>', None, PLANT, "the control port"),
    ('<AvailablePortRange from="48000" to="48300"/>', None, PLANT, "the control port"),
    ('<AvailablePortRange from="50000" to="50010"/>', None, ("127.0.0.1", 50000),
     "the first port of the description's AvailablePortRange 50000-50010"),
    ('<AvailablePortRange from="50000" to="50010"/><AvailablePort port="48151"/>', None,
     ("127.0.0.1", 48151), "the first AvailablePort"),
    ("", None, PLANT, "the control port (the description declares no data port)"),
    ('<AvailablePort port="48151"/>', "10.0.0.2", ("10.0.0.2", 48151), "the first AvailablePort"),
    ('<AvailablePort port="48151"/>', "0.0.0.0", ("127.0.0.1", 48151), "the first AvailablePort"),
])
def test_where_the_commands_go(ports, host, want, why):
    addr, reason = data_address(dcp.parse_slave_description(_xml(ports, host)), PLANT)
    assert addr == want and reason.startswith(why), reason


def test_the_masters_own_description_gives_the_control_port():
    """The description the master builds from its plant FMU when none is given has
    port 0 (it does not know the slave's): the commands go to the control port."""
    from fmpy import read_model_description

    from bench.fmi.freshness import ensure_fmus
    md = read_model_description(str(ensure_fmus(log=lambda *_: None) / "HydraulicPlant.fmu"))
    desc = dcp.description_from_model(md, 500.0, "", 0)
    assert data_address(desc, ("192.168.1.7", 48600))[0] == ("192.168.1.7", 48600)
