"""Units of the FMUs' model descriptions: SI base-unit exponents and UnitDefinitions."""
import re
from xml.etree import ElementTree as ET

__all__ = ["base_exponents", "unit_definitions"]

#: SI base-unit exponents (kg, m, s) of the unit symbols the bench uses.
_BASE = {"m": (0, 1, 0), "s": (0, 0, 1), "kg": (1, 0, 0), "N": (1, 1, -2),
         "Pa": (1, -1, -2), "Hz": (0, 0, -1), "1": (0, 0, 0)}
_TOKEN = re.compile(r"^(kg|Pa|Hz|m|s|N|1)(-?\d+(?:\.\d+)?)?$")


def base_exponents(unit: str):
    """(kg, m, s) exponents of a unit like 'm3/(s.Pa0.5)', or None if not integer.

    Parameters
    ----------
    unit : str
        A unit of the bench's symbols (m, s, kg, N, Pa, Hz, 1) with powers,
        products ``.`` and one ``/``.
    """
    num, _, den = unit.partition("/")
    exps = [0.0, 0.0, 0.0]
    for part, sign in ((num, 1), (den, -1)):
        part = part.strip().strip("()")
        if not part:
            continue
        for tok in re.split(r"\.(?=[A-Za-z])", part):
            m = _TOKEN.match(tok)
            if not m:
                raise ValueError(f"unit {unit!r}: unknown symbol {tok!r}")
            power = float(m.group(2) or 1)
            for i, e in enumerate(_BASE[m.group(1)]):
                exps[i] += sign * power * e
    if any(e != int(e) for e in exps):
        return None
    return tuple(int(e) for e in exps)


def unit_definitions(root: ET.Element, units) -> ET.Element:
    """A fresh <UnitDefinitions> for the units (SI base exponents where known).

    Parameters
    ----------
    root : Element
        The fmiModelDescription element; any old UnitDefinitions is removed
        from it (the caller inserts the new one in schema order).
    units : iterable of str
        The unit names, in order.
    """
    old = root.find("UnitDefinitions")
    if old is not None:
        root.remove(old)
    ud = ET.Element("UnitDefinitions")
    for unit in units:
        u = ET.SubElement(ud, "Unit", name=unit)
        exps = base_exponents(unit)
        if exps is not None and any(exps):
            ET.SubElement(u, "BaseUnit", {k: str(e) for k, e in zip(("kg", "m", "s"), exps) if e})
    return ud
