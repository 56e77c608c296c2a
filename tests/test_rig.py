"""Rig loading: the shipped nominal rig, and errors that name the file and the key."""
import math
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hydroservo.errors import RigError
from hydroservo.parameters import A1, A2, BETA, PLANT_INDEX, STROKE
from hydroservo.plant import check_plant_parameters
from hydroservo.rig import NOMINAL_RIG_FILE, RIG_LAYOUT, load_rig, nominal_rig

SHARED_RIG = Path(__file__).resolve().parents[1].parent / "shared" / "rig" / "nominal.toml"
NOMINAL_TEXT = NOMINAL_RIG_FILE.read_text(encoding="utf-8")


@pytest.mark.skipif(not SHARED_RIG.parents[1].is_dir(), reason="../shared is not beside the checkout")
def test_shipped_nominal_equals_reference_rig():
    data = tomllib.loads(SHARED_RIG.read_text(encoding="utf-8"))
    flat = {k: float(v) for section in data.values() for k, v in section.items()}
    rig = nominal_rig()
    assert rig.values == flat
    assert load_rig(SHARED_RIG).values == rig.values


def test_nominal_values_and_derived_quantities():
    rig = nominal_rig()
    assert rig["stroke"] == 1.22 and rig["mass"] == 454.0 and rig["ps"] == 6.895e6
    assert rig.A1 == pytest.approx(math.pi / 4 * 0.0508 ** 2, rel=1e-15)
    assert rig.A2 == pytest.approx(math.pi / 4 * (0.0508 ** 2 - 0.0254 ** 2), rel=1e-15)
    assert rig.A2 / rig.A1 == pytest.approx(0.75, rel=1e-12)
    assert rig.Ts == 0.002
    P = rig.plant_vector()
    check_plant_parameters(P)
    assert P[A1] == rig.A1 and P[A2] == rig.A2 and P[STROKE] == 1.22 and P[BETA] == 1.0e9
    for key in ("V10", "V20", "mass", "ps", "pr", "c1", "c2", "c3", "c4", "u_max",
                "coulomb_pos", "coulomb_neg", "viscous"):
        assert P[PLANT_INDEX[key]] == rig[key], key
    assert P[PLANT_INDEX["breakaway_pos"]] == rig["coulomb_pos"]


def test_to_toml_round_trip(tmp_path):
    rig = nominal_rig().with_values(beta=8.0e8, c2=3.1e-7)
    path = tmp_path / "rig.toml"
    path.write_text(rig.to_toml(), encoding="utf-8")
    assert load_rig(path).values == rig.values


def _write(tmp_path, text, name="rig.toml"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _set(text, key, value):
    new, n = re.subn(rf"(?m)^{key}\s*=.*$", f"{key} = {value}", text)
    assert n == 1
    return new


def _drop_line(text, pattern):
    new, n = re.subn(rf"(?m)^{pattern}.*\n", "", text)
    assert n == 1
    return new


CASES = {
    "unknown key": (NOMINAL_TEXT.replace("[geometry]\n", "[geometry]\ncolour = 3.0\n"), ["colour", "geometry"]),
    "unknown section": (NOMINAL_TEXT + "\n[bogus]\nx = 1.0\n", ["bogus"]),
    "missing section": (_drop_line(_drop_line(NOMINAL_TEXT, r"\[load\]"), r"mass\s*="), ["load"]),
    "missing key": (_drop_line(NOMINAL_TEXT, r"c3\s*="), ["c3", "valve"]),
    "non-numeric": (_set(NOMINAL_TEXT, "beta", '"stiff"'), ["beta", "stiff"]),
    "boolean": (_set(NOMINAL_TEXT, "mass", "true"), ["mass"]),
    "beta zero": (_set(NOMINAL_TEXT, "beta", "0.0"), ["beta"]),
    "beta negative": (_set(NOMINAL_TEXT, "beta", "-1.0e9"), ["beta"]),
    "rod equals bore": (_set(NOMINAL_TEXT, "rod", "0.0508"), ["rod", "bore"]),
    "rod above bore": (_set(NOMINAL_TEXT, "rod", "0.06"), ["rod", "bore"]),
    "negative friction": (_set(NOMINAL_TEXT, "coulomb_neg", "-5.0"), ["coulomb_neg"]),
    "u_max above 1": (_set(NOMINAL_TEXT, "u_max", "1.5"), ["u_max"]),
    "section not a table": ("load = 454.0\n" + _drop_line(_drop_line(NOMINAL_TEXT, r"\[load\]"),
                                                           r"mass\s*="), ["load"]),
    "not TOML": ("[geometry\nstroke = \n", ["TOML"]),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_rig_file_names_file_and_key(tmp_path, case):
    text, words = CASES[case]
    path = _write(tmp_path, text, f"bad_{case.replace(' ', '_')}.toml")
    with pytest.raises(RigError) as err:
        load_rig(path)
    msg = str(err.value)
    assert str(path) in msg
    for w in words:
        assert w in msg, (w, msg)


def test_missing_file(tmp_path):
    path = tmp_path / "nowhere.toml"
    with pytest.raises(RigError, match=re.escape(str(path))):
        load_rig(path)


def test_layout_covers_every_key_of_the_nominal_file():
    data = tomllib.loads(NOMINAL_TEXT)
    assert {s: tuple(t) for s, t in data.items()} == RIG_LAYOUT


def test_with_values():
    rig = nominal_rig()
    new = rig.with_values(mass=500.0)
    assert new["mass"] == 500.0 and rig["mass"] == 454.0
    with pytest.raises(RigError, match="colour"):
        rig.with_values(colour=1.0)
    with pytest.raises(RigError, match="beta"):
        rig.with_values(beta=-1.0)
    with pytest.raises(RigError, match="rod"):
        rig.with_values(rod=0.1)
    assert np.array_equal(rig.with_values().plant_vector(), rig.plant_vector())
