"""The DCP slave description (dcpSlaveDescription XML): built from an FMU's
model description, written and read back."""
import uuid as _uuid
import xml.etree.ElementTree as ET
from dataclasses import dataclass

from bench.hil.dcp.constants import DataType

__all__ = ["FMI_TO_DCP", "SlaveVariable", "SlaveDescription", "fmu_uuid", "description_from_model",
           "slave_description_xml", "parse_slave_description"]

#: FMI 2 type -> DCP data type of the slave description.
FMI_TO_DCP = {"Real": DataType.float64, "Integer": DataType.int32,
              "Enumeration": DataType.int32, "Boolean": DataType.uint8}
_XML_TYPE = {DataType.float64: "Float64", DataType.int32: "Int32", DataType.uint8: "Uint8"}
_XML_TYPE_BACK = {v: k for k, v in _XML_TYPE.items()}

@dataclass
class SlaveVariable:
    name: str
    vr: int
    causality: str        # input, output, parameter
    dtype: DataType
    unit: str = ""
    start: object = None
    description: str = ""


@dataclass
class SlaveDescription:
    name: str
    uuid: _uuid.UUID
    variables: list
    numerator: int = 1
    denominator: int = 500
    host: str = "127.0.0.1"
    port: int = 0

    def var(self, name):
        for v in self.variables:
            if v.name == name:
                return v
        raise KeyError(f"slave {self.name} has no variable '{name}'")

    def by_vr(self):
        return {v.vr: v for v in self.variables}

    @property
    def Ts(self):
        return self.numerator / self.denominator


def fmu_uuid(guid):
    """The DCP slave uuid of an FMU: its GUID if it is one, else a uuid5 of it."""
    try:
        return _uuid.UUID(str(guid).strip("{}"))
    except ValueError:
        return _uuid.uuid5(_uuid.NAMESPACE_URL, f"fmi-guid:{guid}")


def description_from_model(md, rate=500.0, host="127.0.0.1", port=0):
    """A :class:`SlaveDescription` from an FMU's model description
    (``fmpy.read_model_description``): its inputs, outputs and parameters
    with value references, types, units and start values."""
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
                            host, port)


def slave_description_xml(desc):
    """The DCP slave description XML (dcpSlaveDescription, DCP 1.0) of ``desc``."""
    root = ET.Element("dcpSlaveDescription", dcpMajorVersion="1", dcpMinorVersion="0",
                      dcpSlaveName=desc.name, uuid=str(desc.uuid),
                      variableNamingConvention="flat",
                      description=f"{desc.name} FMU served by python -m bench hil")
    op = ET.SubElement(root, "OpMode")
    ET.SubElement(op, "SoftRealTime")
    tr = ET.SubElement(root, "TimeRes")
    ET.SubElement(tr, "Resolution", numerator=str(desc.numerator),
                  denominator=str(desc.denominator), fixed="true")
    tp = ET.SubElement(root, "TransportProtocols")
    udp = ET.SubElement(tp, "UDP_IPv4", maxPduSize="65507")
    ET.SubElement(udp, "Control", host=desc.host, port=str(desc.port))
    dio = ET.SubElement(udp, "DAT_input_output", host=desc.host)
    ET.SubElement(dio, "AvailablePort", port=str(desc.port))
    ET.SubElement(root, "CapabilityFlags", canAcceptConfigPdus="true", canHandleReset="true",
                  canHandleVariableSteps="false", canProvideLogOnRequest="false",
                  canProvideLogOnNotification="false")
    vs = ET.SubElement(root, "Variables")
    tag = {"input": "Input", "output": "Output", "parameter": "Parameter"}
    for v in desc.variables:
        attrs = {"name": v.name, "valueReference": str(v.vr)}
        if v.description:
            attrs["description"] = v.description
        el = ET.SubElement(vs, "Variable", **attrs)
        c = ET.SubElement(el, tag[v.causality])
        t_attrs = {}
        if v.start is not None:
            t_attrs["start"] = str(v.start)
        if v.unit:
            t_attrs["unit"] = v.unit
        ET.SubElement(c, _XML_TYPE[v.dtype], **t_attrs)
        if v.causality == "output":
            ET.SubElement(c, "Dependencies")
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def parse_slave_description(text):
    """A :class:`SlaveDescription` from slave description XML."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ValueError(f"not a DCP slave description ({exc})") from None
    if root.tag != "dcpSlaveDescription":
        raise ValueError(f"root element is <{root.tag}>, expected <dcpSlaveDescription>")
    res = root.find("TimeRes/Resolution")
    num = int(res.get("numerator", "1")) if res is not None else 1
    den = int(res.get("denominator", "500")) if res is not None else 500
    ctrl = root.find("TransportProtocols/UDP_IPv4/Control")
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
                            int(ctrl.get("port", "0")) if ctrl is not None else 0)

