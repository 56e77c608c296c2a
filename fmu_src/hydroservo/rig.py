"""Rigs: the nominal parameters of a servo rig, read from TOML.

The layout is the one of ``nominal.toml`` (shipped with the package, a copy
of the project's reference rig): sections ``geometry``, ``load``, ``supply``,
``fluid``, ``valve``, ``friction``, ``sampling``, ``sensors``.  Every key is
required; an unknown key or a missing section is an error naming the file and
the key.  All values are SI.
"""
import math

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10 (an FMU in an older host Python)
    from . import _toml as tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

from .errors import RigError
from .parameters import EFFECTS_OFF, plant_vector

NOMINAL_RIG_FILE = Path(__file__).with_name("nominal.toml")

#: section -> keys of the rig layout
RIG_LAYOUT = {
    "geometry": ("stroke", "bore", "rod", "V10", "V20"),
    "load": ("mass",),
    "supply": ("ps", "pr"),
    "fluid": ("beta",),
    "valve": ("c1", "c2", "c3", "c4", "u_max"),
    "friction": ("coulomb_pos", "coulomb_neg", "viscous"),
    "sampling": ("rate", "adc_bits"),
    "sensors": ("position_range", "pressure_range"),
}

#: keys that must be strictly positive
_POSITIVE = {"stroke", "bore", "V10", "V20", "mass", "ps", "beta", "c1", "c2",
             "c3", "c4", "u_max", "rate", "adc_bits", "position_range", "pressure_range"}
#: keys that must be >= 0
_NON_NEGATIVE = {"rod", "pr", "coulomb_pos", "coulomb_neg", "viscous"}


@dataclass(frozen=True)
class Rig:
    """The nominal parameters of one rig (SI units) and where they came from."""

    values: dict
    source: str = "<built-in nominal>"
    #: ``[effects.NAME]`` tables of the rig file (unmodelled effects, e.g. as
    #: exported by ``bench diagnose --export``): read by the rig emulator only.
    effects: dict = field(default_factory=dict, compare=False)
    _cache: dict = field(default_factory=dict, compare=False, repr=False)

    def __getitem__(self, key):
        return self.values[key]

    @property
    def A1(self):
        """Piston area, side 1 (cap end), m^2."""
        return math.pi * self["bore"] ** 2 / 4.0

    @property
    def A2(self):
        """Annulus area, side 2 (rod end), m^2."""
        return math.pi * (self["bore"] ** 2 - self["rod"] ** 2) / 4.0

    @property
    def Ts(self):
        """Sampling period, s."""
        return 1.0 / self["rate"]

    def plant_values(self):
        """``{name: value}`` for every plant parameter, effects off."""
        v = self.values
        out = dict(EFFECTS_OFF)
        out.update(
            stroke=v["stroke"], A1=self.A1, A2=self.A2, V10=v["V10"], V20=v["V20"],
            mass=v["mass"], ps=v["ps"], pr=v["pr"], beta=v["beta"],
            c1=v["c1"], c2=v["c2"], c3=v["c3"], c4=v["c4"], u_max=v["u_max"],
            coulomb_pos=v["coulomb_pos"], coulomb_neg=v["coulomb_neg"], viscous=v["viscous"],
            breakaway_pos=v["coulomb_pos"], breakaway_neg=v["coulomb_neg"],
        )
        return out

    def plant_vector(self):
        """The plant parameter vector ``P`` of this rig (nominal model)."""
        return plant_vector(self.plant_values())

    def with_values(self, **changes):
        """A copy with some rig values replaced (same keys as the TOML)."""
        unknown = set(changes) - {k for keys in RIG_LAYOUT.values() for k in keys}
        if unknown:
            raise RigError(f"{self.source}: unknown rig key(s) {sorted(unknown)}")
        vals = dict(self.values)
        vals.update({k: float(v) for k, v in changes.items()})
        return validate_rig(vals, self.source)

    def to_toml(self):
        """The rig in the layout of ``nominal.toml``."""
        lines = []
        for section, keys in RIG_LAYOUT.items():
            lines.append(f"[{section}]")
            for k in keys:
                val = self.values[k]
                lines.append(f"{k} = {int(val) if k == 'adc_bits' else repr(float(val))}")
            lines.append("")
        return "\n".join(lines)


def validate_rig(values, source="<rig>"):
    """Check ranges and geometry of a flat ``{key: value}`` rig, return a Rig."""
    for key, val in values.items():
        if not isinstance(val, (int, float)) or isinstance(val, bool) or not math.isfinite(val):
            raise RigError(f"{source}: {key} = {val!r} is not a finite number")
        if key in _POSITIVE and val <= 0:
            raise RigError(f"{source}: {key} = {val!r} must be > 0")
        if key in _NON_NEGATIVE and val < 0:
            raise RigError(f"{source}: {key} = {val!r} must be >= 0")
    if values["rod"] >= values["bore"]:
        raise RigError(f"{source}: rod = {values['rod']!r} must be smaller than bore = {values['bore']!r}")
    if values["u_max"] > 1.0:
        raise RigError(f"{source}: u_max = {values['u_max']!r} must be <= 1 (commands are normalised)")
    if values["pr"] >= values["ps"]:
        raise RigError(f"{source}: pr = {values['pr']!r} must be below ps = {values['ps']!r}")
    return Rig({k: float(v) for k, v in values.items()}, source)


def parse_rig(data, source="<rig>"):
    """Rig from the parsed TOML mapping ``data`` (layout of nominal.toml)."""
    values = {}
    for section in data:
        if section not in RIG_LAYOUT and section != "effects":  # [effects.NAME]: Rig.effects
            raise RigError(f"{source}: unknown section [{section}] "
                           f"(expected {', '.join(RIG_LAYOUT)})")
    for section, keys in RIG_LAYOUT.items():
        if section not in data:
            raise RigError(f"{source}: missing section [{section}]")
        table = data[section]
        if not isinstance(table, dict):
            raise RigError(f"{source}: [{section}] must be a table")
        for key in table:
            if key not in keys:
                raise RigError(f"{source}: unknown key '{key}' in [{section}] "
                               f"(expected {', '.join(keys)})")
        for key in keys:
            if key not in table:
                raise RigError(f"{source}: missing key '{key}' in [{section}]")
            values[key] = table[key]
    rig = validate_rig(values, source)
    effects = data.get("effects", {})
    if not isinstance(effects, dict) or not all(isinstance(t, dict) for t in effects.values()):
        raise RigError(f"{source}: [effects] must hold tables [effects.NAME] of effect parameters")
    return replace(rig, effects=dict(effects)) if effects else rig


def load_rig(path=None):
    """Read a rig TOML file; ``None`` gives the shipped nominal rig."""
    path = Path(path) if path is not None else NOMINAL_RIG_FILE
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise RigError(f"{path}: cannot read rig file ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise RigError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RigError(f"{path}: not valid TOML ({exc})") from None
    return parse_rig(data, str(path))


def nominal_rig():
    """The project's default rig (a copy of shared/rig/nominal.toml)."""
    return load_rig(None)
