"""The DCP slave description (dcpSlaveDescription XML, DCP 1.0): built from an
FMU's model description, written and read back.

The XML follows the schema rules that DCPLib's reader enforces (the XSD 1.1
assertions ``xmllint`` cannot check): every Parameter has
``variability="fixed"`` (set in CONFIGURATION, applied at STC_configure;
the slave has no tunable parameters), inputs and outputs are
``continuous``; every Output declares its steps (``fixedSteps="true"
defaultSteps="1"``) and ``initialization="true"`` (its value exists after
STC_initialize, so a data id of outputs may have the scope Initialization:
STC_send_outputs sends it); the Resolution 1/rate is ``fixed``;
``canMonitorHeartbeat`` is true exactly when a ``<Heartbeat>`` element
declares the maximum interval between two INF_state of the master.
"""
import uuid as _uuid
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from fractions import Fraction

from bench.hil.dcp.constants import DataType

__all__ = ["FMI_TO_DCP", "SlaveVariable", "SlaveDescription", "fmu_uuid", "description_from_model",
           "slave_description_xml", "parse_slave_description"]

#: FMI 2 type -> DCP data type of the slave description.
FMI_TO_DCP = {"Real": DataType.float64, "Integer": DataType.int32,
              "Enumeration": DataType.int32, "Boolean": DataType.uint8}
_XML_TYPE = {d: d.name.capitalize() for d in DataType if d not in (DataType.string,
                                                                      DataType.binary)}
_XML_TYPE_BACK = {v: k for k, v in _XML_TYPE.items()}


@dataclass
class SlaveVariable:
    """One variable of a slave description (causality input, output or parameter)."""

    name: str
    vr: int
    causality: str        # input, output, parameter
    dtype: DataType
    unit: str = ""
    start: object = None
    description: str = ""


@dataclass
class SlaveDescription:
    """What a master needs to know of a slave: uuid, variables, time
    resolution, control address, heartbeat (seconds, None: not monitored), and
    where it takes DAT_input_output: ``data_host`` (of the UDP_IPv4
    ``DAT_input_output`` element; "" when not given), the ports listed as
    ``AvailablePort`` (``data_ports``) and the ``AvailablePortRange`` bounds,
    inclusive (``data_port_ranges``: ``[(from, to)]``)."""

    name: str
    uuid: _uuid.UUID
    variables: list
    numerator: int = 1
    denominator: int = 500
    host: str = "127.0.0.1"
    port: int = 0
    heartbeat: float | None = None
    data_ports: list = field(default_factory=list)
    data_port_ranges: list = field(default_factory=list)
    data_host: str = ""

    def var(self, name: str) -> SlaveVariable:
        """The variable called ``name`` (KeyError with the slave's name if none)."""
        for v in self.variables:
            if v.name == name:
                return v
        raise KeyError(f"slave {self.name} has no variable '{name}'")

    def by_vr(self) -> dict:
        """{value reference: variable}."""
        return {v.vr: v for v in self.variables}

    @property
    def Ts(self) -> float:
        return self.numerator / self.denominator

    def accepts_data_port(self, port: int) -> bool:
        """True if the description lists ``port`` for DAT_input_output (as
        AvailablePort or inside an AvailablePortRange)."""
        return port in self.data_ports or any(lo <= port <= hi for lo, hi in self.data_port_ranges)


def fmu_uuid(guid: str) -> _uuid.UUID:
    """The DCP slave uuid of an FMU: its GUID if it is one, else a uuid5 of it.

    Parameters
    ----------
    guid : str
        The FMU's guid (FMI 2) or instantiation token.
    """
    try:
        return _uuid.UUID(str(guid).strip("{}"))
    except ValueError:
        return _uuid.uuid5(_uuid.NAMESPACE_URL, f"fmi-guid:{guid}")


def description_from_model(md, rate: float = 500.0, host: str = "127.0.0.1", port: int = 0,
                           heartbeat: float | None = None) -> SlaveDescription:
    """A :class:`SlaveDescription` from an FMU's model description.

    Parameters
    ----------
    md
        ``fmpy.read_model_description`` of the FMU: its inputs, outputs and
        parameters give the variables (value references, types, units, starts).
    rate
        Sample rate, Hz: the fixed time resolution is 1/rate.
    host, port
        The slave's control (and data) address.
    heartbeat
        Seconds the slave waits for the master's INF_state before it goes to
        ERROR_HANDLING; None: no heartbeat monitoring.
    """
    units = {}
    for v in md.modelVariables:
        if v.causality not in ("input", "output", "parameter"):
            continue
        if v.type not in FMI_TO_DCP:
            continue
        unit = v.unit or (v.declaredType.unit if getattr(v, "declaredType", None) is not None
                          and getattr(v.declaredType, "unit", None) else "")
        units[v.name] = SlaveVariable(v.name, int(v.valueReference), v.causality,
                                      FMI_TO_DCP[v.type], unit or "", v.start, v.description or "")
    den = int(round(rate))
    return SlaveDescription(md.modelName, fmu_uuid(md.guid), list(units.values()), 1, den,
                            host, port, heartbeat, [port])


def _start_text(v):
    if v.start is None:
        return None
    if v.dtype in (DataType.float32, DataType.float64):
        return repr(float(v.start))
    if isinstance(v.start, str) and v.start.lower() in ("true", "false"):
        return "1" if v.start.lower() == "true" else "0"
    return str(int(float(v.start)))


def slave_description_xml(desc: SlaveDescription) -> str:
    """The DCP slave description XML (dcpSlaveDescription, DCP 1.0) of ``desc``.

    Parameters
    ----------
    desc : SlaveDescription
        The slave to describe.
    """
    root = ET.Element("dcpSlaveDescription", dcpMajorVersion="1", dcpMinorVersion="0",
                      dcpSlaveName=desc.name, uuid=str(desc.uuid),
                      variableNamingConvention="flat",
                      description=f"{desc.name} FMU served by python -m bench hil")
    op = ET.SubElement(root, "OpMode")
    ET.SubElement(op, "SoftRealTime")
    tr = ET.SubElement(root, "TimeRes")
    ET.SubElement(tr, "Resolution", numerator=str(desc.numerator),
                  denominator=str(desc.denominator), fixed="true")
    if desc.heartbeat is not None:
        hb = ET.SubElement(root, "Heartbeat")
        f = Fraction(desc.heartbeat).limit_denominator(1000)
        ET.SubElement(hb, "MaximumPeriodicInterval", numerator=str(f.numerator),
                      denominator=str(f.denominator))
    tp = ET.SubElement(root, "TransportProtocols")
    udp = ET.SubElement(tp, "UDP_IPv4", maxPduSize="65507")
    ET.SubElement(udp, "Control", host=desc.host, port=str(desc.port))
    dio = ET.SubElement(udp, "DAT_input_output", host=desc.host)
    for p in (desc.data_ports or [desc.port]):
        ET.SubElement(dio, "AvailablePort", port=str(p))
    ET.SubElement(root, "CapabilityFlags", canAcceptConfigPdus="true", canHandleReset="true",
                  canHandleVariableSteps="false",
                  canMonitorHeartbeat="true" if desc.heartbeat is not None else "false",
                  canProvideLogOnRequest="false", canProvideLogOnNotification="false")
    vs = ET.SubElement(root, "Variables")
    tag = {"input": "Input", "output": "Output", "parameter": "Parameter"}
    for v in desc.variables:
        attrs = {"name": v.name, "valueReference": str(v.vr),
                 "variability": "fixed" if v.causality == "parameter" else "continuous"}
        if v.description:
            attrs["description"] = v.description
        el = ET.SubElement(vs, "Variable", **attrs)
        c_attrs = {}
        if v.causality == "output":
            c_attrs = {"defaultSteps": "1", "fixedSteps": "true", "initialization": "true"}
        c = ET.SubElement(el, tag[v.causality], **c_attrs)
        t_attrs = {}
        start = _start_text(v)
        if start is not None:
            t_attrs["start"] = start
        if v.unit:
            t_attrs["unit"] = v.unit
        ET.SubElement(c, _XML_TYPE[v.dtype], **t_attrs)
        if v.causality == "output":
            ET.SubElement(c, "Dependencies")
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def parse_slave_description(text: str) -> SlaveDescription:
    """A :class:`SlaveDescription` from slave description XML (ValueError if it is none).

    Parameters
    ----------
    text : str
        The XML.
    """
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ValueError(f"not a DCP slave description ({exc})") from None
    if root.tag != "dcpSlaveDescription":
        raise ValueError(f"root element is <{root.tag}>, expected <dcpSlaveDescription>")
    try:
        res = root.find("TimeRes/Resolution")
        num = int(res.get("numerator", "1")) if res is not None else 1
        den = int(res.get("denominator", "500")) if res is not None else 500
        ctrl = root.find("TransportProtocols/UDP_IPv4/Control")
        hb = root.find("Heartbeat/MaximumPeriodicInterval")
        heartbeat = (int(hb.get("numerator")) / int(hb.get("denominator"))
                     if hb is not None else None)
        dio = "TransportProtocols/UDP_IPv4/DAT_input_output"
        ports = [int(p.get("port")) for p in root.findall(f"{dio}/AvailablePort")]
        ranges = [(int(r.get("from")), int(r.get("to")))
                  for r in root.findall(f"{dio}/AvailablePortRange")]
        if any(lo > hi for lo, hi in ranges):
            raise ValueError(f"AvailablePortRange from > to: {ranges}")
        dio_el = root.find(dio)
        variables = []
        back = {"Input": "input", "Output": "output", "Parameter": "parameter"}
        for el in root.findall("Variables/Variable"):
            for child in el:
                if child.tag in back:
                    tnode = next(iter(child), None)
                    if tnode is None or tnode.tag not in _XML_TYPE_BACK:
                        continue
                    variables.append(SlaveVariable(el.get("name"), int(el.get("valueReference")),
                                                   back[child.tag], _XML_TYPE_BACK[tnode.tag],
                                                   tnode.get("unit", ""), tnode.get("start"),
                                                   el.get("description", "")))
        return SlaveDescription(root.get("dcpSlaveName"), _uuid.UUID(root.get("uuid")), variables,
                                num, den, ctrl.get("host", "") if ctrl is not None else "",
                                int(ctrl.get("port", "0")) if ctrl is not None else 0,
                                heartbeat, ports, ranges,
                                dio_el.get("host", "") if dio_el is not None else "")
    except (TypeError, ValueError, ZeroDivisionError) as exc:
        raise ValueError(f"not a valid DCP slave description ({exc})") from None
