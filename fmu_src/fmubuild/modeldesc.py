"""Rewrites of the model descriptions pythonfmu and pythonfmu3 write.

FMI 2 (pythonfmu 0.7.0): the capability flags, UnitDefinitions for every
unit used (with SI base-unit exponents where they are integers),
ModelStructure Outputs with ``dependencies=""`` (no direct feedthrough:
outputs change in doStep only) and InitialUnknowns for outputs that are not
initial="exact", Integer variables never continuous.

FMI 3 (pythonfmu3 0.3.4): the capability flags, UnitDefinitions,
descriptions checked.
"""
from xml.etree import ElementTree as ET

from .units import unit_definitions

__all__ = ["FMI2_OPTIONS", "FMI3_OPTIONS", "rewrite_fmi2", "rewrite_fmi3"]

FMI2_OPTIONS = dict(needsExecutionTool=False, canHandleVariableCommunicationStepSize=True,
                    canGetAndSetFMUstate=True, canSerializeFMUstate=True)

_FMI3_COMMON = dict(needsExecutionTool=False, canGetAndSetFMUState=True, canSerializeFMUState=True)
FMI3_OPTIONS = {"HydraulicPlant3": dict(_FMI3_COMMON, canHandleVariableCommunicationStepSize=True),
                "HydraulicPlantME": dict(_FMI3_COMMON, needsCompletedIntegratorStep=False)}


def _text(root):
    ET.indent(root, space="  ")
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8") + b"\n"


def rewrite_fmi2(xml_bytes: bytes, strict: bool = True):
    """The fixed FMI 2 modelDescription.xml (bytes) and a list of what was changed.

    Parameters
    ----------
    xml_bytes : bytes
        pythonfmu's modelDescription.xml.
    strict : bool
        Refuse a variable without description or a Real without unit (the
        bench's FMUs); False for a user's script (stock pythonfmu writes no
        units): such variables are listed in the notes instead.
    """
    root = ET.fromstring(xml_bytes)
    notes = []
    cs = root.find("CoSimulation")
    for k, v in FMI2_OPTIONS.items():
        if cs.get(k) != str(v).lower():
            cs.set(k, str(v).lower())
            notes.append(f"CoSimulation {k}={str(v).lower()}")
    variables = root.find("ModelVariables")
    svs = list(variables)
    units = []
    for sv in svs:
        typ = sv[0]
        if typ.tag != "Real" and sv.get("variability") == "continuous":
            fixed = "fixed" if sv.get("causality") == "parameter" else "discrete"
            sv.set("variability", fixed)
            notes.append(f"{sv.get('name')}: variability {fixed}")
        if not sv.get("description"):
            if strict:
                raise ValueError(f"variable {sv.get('name')} has no description")
            notes.append(f"{sv.get('name')}: no description")
        if typ.tag == "Real":
            unit = typ.get("unit")
            if not unit and strict:
                raise ValueError(f"Real variable {sv.get('name')} has no unit")
            if unit and unit not in units:
                units.append(unit)
    if units:  # (a user's script may declare none: no empty UnitDefinitions)
        ud = unit_definitions(root, units)  # right after CoSimulation (schema order)
        root.insert(list(root).index(cs) + 1, ud)
    ms = root.find("ModelStructure")
    root.remove(ms)
    ms = ET.SubElement(root, "ModelStructure")
    outputs = [(i + 1, sv) for i, sv in enumerate(svs) if sv.get("causality") == "output"]
    if outputs:
        node = ET.SubElement(ms, "Outputs")
        for idx, _ in outputs:
            ET.SubElement(node, "Unknown", index=str(idx), dependencies="")
    calc = [idx for idx, sv in outputs if sv.get("initial", "calculated") != "exact"]
    calc += [i + 1 for i, sv in enumerate(svs) if sv.get("causality") == "calculatedParameter"]
    if calc:
        node = ET.SubElement(ms, "InitialUnknowns")
        for idx in sorted(calc):
            ET.SubElement(node, "Unknown", index=str(idx))
        notes.append(f"InitialUnknowns {sorted(calc)}")
    return _text(root), notes


def rewrite_fmi3(xml_bytes: bytes, model: str):
    """The fixed FMI 3 modelDescription.xml (bytes) and notes of what was changed.

    Parameters
    ----------
    xml_bytes : bytes
        pythonfmu3's modelDescription.xml.
    model : str
        The model name (selects the capability flags).
    """
    root = ET.fromstring(xml_bytes)
    notes = []
    for tag in ("CoSimulation", "ModelExchange"):
        node = root.find(tag)
        if node is None:
            continue
        for k, v in FMI3_OPTIONS[model].items():
            if node.get(k) != str(v).lower():
                node.set(k, str(v).lower())
                notes.append(f"{tag} {k}={str(v).lower()}")
    variables = root.find("ModelVariables")
    units = []
    for sv in variables:
        if not sv.get("description"):
            raise ValueError(f"{model}: variable {sv.get('name')} has no description")
        if sv.tag == "Float64":
            unit = sv.get("unit")
            if not unit:
                raise ValueError(f"{model}: Float64 variable {sv.get('name')} has no unit")
            if unit not in units:
                units.append(unit)
    ud = unit_definitions(root, units)
    # schema order: ModelExchange/CoSimulation, UnitDefinitions, TypeDefinitions, LogCategories ...
    last = max(list(root).index(n) for n in root if n.tag in ("ModelExchange", "CoSimulation"))
    root.insert(last + 1, ud)
    return _text(root), notes
