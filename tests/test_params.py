"""Tests of reflexjax.params: the 82-parameter table, conversions and JSON IO (spec §6, §4.5, §11)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reflexjax import params as P
from reflexjax.errors import UserError

DEG = math.pi / 180.0

# Value column "p·s" of spec §6.2, rows 1…82, typed from the table (units dropped).
SPEC_VALUES = (
    "4.216", "62.19", "-0.02528", "-0.01104", "0.8328",  # 1-5
    "0.0005705", "0.04853", "0.03652", "0.0001887", "0.04463",  # 6-10
    "0.001741", "0.005972", "0.029", "4.792e-05", "0.5829",  # 11-15
    "2.841", "1.138", "0.1172", "2.395", "0.06797",  # 16-20
    "1.223", "0.7573", "1.396", "0.1504", "0.1709",  # 21-25
    "0.4729", "0.1465", "1.271", "0.05408", "0.01207",  # 26-30
    "0.02253", "0.05459", "0.1177", "-0.1314", "0.6838",  # 31-35
    "0.0006923", "0.03229", "-0.003956", "-9.894e-05", "0.001147",  # 36-40
    "0.03715", "-0.0006388", "0.008516", "-0.0006486", "0.08704",  # 41-45
    "0.8531", "0.2102", "-0.8629", "0.4849", "0.5531",  # 46-50
    "0.2016", "1.252", "0.06471", "7.285", "11.3",  # 51-55
    "-1.117", "0.6804", "-0.0005194", "-1.529", "0.09271",  # 56-60
    "0.004817", "0.2566", "15.54", "1.324", "-0.5495",  # 61-65
    "16.17", "19.23", "0.004258", "0.001451", "0.3774",  # 66-70
    "3.564", "0.7011", "0.3503", "0.08885", "2.007",  # 71-75
    "0.00526", "-0.0005467", "7.226e-05", "1.132", "3.651",  # 76-80
    "1.79", "0.7357",  # 81-82
)  # fmt: skip


def _half_unit(x: float, digits: int) -> float:
    """Half a unit in the ``digits``-th significant digit of ``x``."""
    return 0.5 * 10.0 ** (math.floor(math.log10(abs(x))) - digits + 1)


def _write(path: Path, obj: object) -> Path:
    path.write_text(json.dumps(obj))
    return path


def _reject(path: Path, *fragments: str) -> str:
    """load_json(path) must raise a one-line UserError naming the file and containing the fragments."""
    with pytest.raises(UserError) as info:
        P.load_json(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert str(path) in msg
    for frag in fragments:
        assert frag in msg, msg
    return msg


# --- table -----------------------------------------------------------------------------------------------


def test_table_shape_groups_and_names() -> None:
    assert P.N_PARAMS == 82 == len(P.PARAMS) == len(SPEC_VALUES)
    assert [p.index for p in P.PARAMS] == list(range(1, 83))
    counts = {g: sum(p.group == g for p in P.PARAMS) for g in P.GROUPS}
    assert counts == {"foot_placement": 7, "stance": 40, "swing": 31, "transition": 4}
    assert len(set(P.NAMES)) == 82 and all(n.isascii() for n in P.NAMES)
    fields = {f.name for f in dataclasses.fields(P.Control)} - {"S0st", "S0sw", "phi_clr"}
    prestim = {f"S0{ph}_{m}" for ph in ("st", "sw") for m in P.MUSCLES}
    assert set(P.NAMES) == fields | prestim
    assert P.MUSCLES == ("HAB", "HAD", "HFL", "GLU", "HAM", "RF", "VAS", "BFSH", "GAS", "SOL", "TA")


def test_spot_rows_of_code_order() -> None:
    by_index = {p.index: p for p in P.PARAMS}
    expected = {1: "theta_tgt", 5: "l_clr", 6: "S0st_HFL", 14: "S0st_TA", 36: "S0sw_HFL", 45: "dalpha",
                58: "S_thr", 63: "K_st", 65: "phi_r0", 68: "S0st_HAB", 78: "S0sw_HAD",
                82: "K_sw_f"}  # fmt: skip
    assert {i: by_index[i].name for i in expected} == expected
    assert {p.index for p in P.PARAMS if p.group == "transition"} == {63, 64, 81, 82}
    assert {p.index for p in P.PARAMS if p.group == "foot_placement"} == {2, 3, 4, 5, 65, 66, 67}


def test_value_column_reproduced_for_every_row() -> None:
    values = P.scaled_values(P.default_raw())
    for spec, value, printed in zip(P.PARAMS, values, SPEC_VALUES, strict=True):
        # agreement to 3 significant digits (robust against double rounding of the printed 4 digits)
        assert abs(value - float(printed)) <= _half_unit(float(printed), 3), (spec.index, value, printed)
        # the table prints 4 significant digits (%.4g); every row reproduces them exactly
        assert f"{value:.4g}" == printed, (spec.index, value, printed)


def test_exact_scale_formulas() -> None:
    """§11.1: rows 48, 53, 54 need the exact scales; the rounded printed scales miss the 4th digit."""
    assert P.C_RF == pytest.approx(0.23997, abs=5e-6)
    assert P.C_HAM == pytest.approx(0.32712, abs=5e-6)
    assert P.C_HAB == pytest.approx(0.25396, abs=5e-6)
    assert P.C_HAD == pytest.approx(0.20394, abs=5e-6)
    raw = P.default_raw()
    for row, rounded, printed in ((48, 1.528, -0.8629), (53, 0.3429, 0.06471), (54, 10.42, 7.285)):
        spec = P.PARAMS[row - 1]
        assert f"{raw[row - 1] * spec.scale:.4g}" == f"{printed:.4g}"
        assert f"{raw[row - 1] * rounded:.4g}" != f"{printed:.4g}"
    assert P.PARAMS[32].scale == P.PARAMS[50].scale == pytest.approx(0.636, abs=1e-12)


def test_default_raw_matches_table_and_bounds() -> None:
    raw = P.default_raw()
    assert raw.shape == (82,) and raw.dtype == np.float64
    np.testing.assert_array_equal(raw, [p.raw_default for p in P.PARAMS])
    assert np.all(P.LOWER <= raw) and np.all(raw <= P.UPPER)
    raw[0] = 99.0  # a copy: the shipped default is not mutated
    assert P.default_raw()[0] == pytest.approx(4.21577)


def test_physical_values_sign_convention() -> None:
    phys = P.physical_values(P.default_raw())
    assert phys["cd_s"] == pytest.approx(0.02528165)  # °/m, §11.2: physical c = −(p·s)
    assert phys["cv_s"] == pytest.approx(0.01103890)
    assert phys["theta_tgt"] == pytest.approx(4.21577)
    assert phys["phi_r0"] == pytest.approx(-0.54952)
    assert phys["l_clr"] == pytest.approx(0.83281725)


# --- conversion to Control ------------------------------------------------------------------------------


def test_to_control_unit_conversions() -> None:
    c = P.to_control(P.default_raw())
    assert c.theta_tgt.shape == (2,) and c.S0st.shape == (2, 11) and c.S0sw.shape == (2, 11)
    approx = lambda x: pytest.approx(x, rel=1e-5)
    assert np.asarray(c.theta_tgt) == approx([4.21577 * DEG] * 2)
    assert float(c.alpha0_s[0]) == approx(0.888476 * 70.0 * DEG)
    assert float(c.cd_s[0]) == approx(0.02528165 * DEG)  # rad/m, positive in the form α0 − c_d d
    assert float(c.cv_s[0]) == approx(0.01103890 * DEG)
    assert float(c.l_clr[0]) == approx(0.83281725)  # m
    assert float(c.phi_r0[0]) == approx(-0.54952 * DEG)
    assert float(np.pi / 2 - c.phi_r0[0]) == approx(90.54952 * DEG)  # α0^f = 90° − φ_r0
    assert float(c.cd_f[0]) == approx(16.1743 * DEG)
    assert float(c.cv_f[0]) == approx(19.2275 * DEG)
    assert float(c.dalpha[0]) == approx(0.087038 * DEG)
    assert float(c.KP_HAB3[0]) == approx(1.48497 * 2.4)  # 1/rad stays 1/rad
    assert float(c.GV_HFL6[0]) == approx(0.420413 * 0.5)  # s/l_opt stays s/l_opt
    assert float(c.loff_TA5st[0]) == approx(0.185006 * 0.636)  # l_opt stays l_opt
    assert float(c.G_BFSH8[0]) == approx(0.699237 * 2.5 / 0.23997)
    assert float(c.K_st[1]) == approx(15.5414)
    # prestimulations in muscle order HAB, HAD, HFL, GLU, HAM, RF, VAS, BFSH, GAS, SOL, TA
    s0st = [0.00425789, 0.00145051, 0.000570540, 0.04853015, 0.0365209, 0.000188693,
            0.04462952, 0.001740632, 0.00597198, 0.0290027, 4.79247e-05]  # fmt: skip
    s0sw = [-0.000546724, 7.22567e-05, 0.000692323, 0.0322916, -0.00395567, -9.89445e-05,
            0.00114743, 0.0371462, -0.000638828, 0.00851617, -0.000648571]  # fmt: skip
    np.testing.assert_allclose(np.asarray(c.S0st), [s0st] * 2, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(c.S0sw), [s0sw] * 2, rtol=1e-5)
    assert float(c.phi_clr[0]) == approx(math.acos((2 * 0.46**2 - 0.83281725**2) / (2 * 0.46**2)))


@pytest.mark.parametrize("l_clr, deg", [(0.87, 142.0), (0.75, 109.2)])
def test_phi_clr_paper_values(l_clr: float, deg: float) -> None:
    assert math.degrees(float(P.phi_clr_from_lclr(jnp.asarray(l_clr)))) == pytest.approx(deg, abs=0.05)


def test_phi_clr_saturates_without_nan() -> None:
    for l_clr in (0.92, 0.93, 1.0, 5.0):
        assert float(P.phi_clr_from_lclr(jnp.asarray(l_clr))) == pytest.approx(math.pi)
    raw = P.default_raw()
    raw[P.INDEX["l_clr"]] = 1.1  # 0.935 m > l_t + l_s, inside the bounds
    c = P.to_control(raw)
    assert np.all(np.isfinite(np.asarray(c.phi_clr)))
    assert float(c.phi_clr[0]) == pytest.approx(math.pi)


def test_to_control_jit_vmap_and_two_legs() -> None:
    base = P.default_raw()
    pop = base + 0.01 * np.random.default_rng(0).standard_normal((16, 82))
    cs = jax.jit(jax.vmap(P.to_control))(jnp.asarray(pop))
    assert cs.theta_tgt.shape == (16, 2) and cs.S0st.shape == (16, 2, 11) and cs.phi_clr.shape == (16, 2)
    single = P.to_control(pop[3])
    np.testing.assert_allclose(np.asarray(cs.G_VAS1[3]), np.asarray(single.G_VAS1), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(cs.S0sw[3]), np.asarray(single.S0sw), rtol=1e-6)

    two = np.stack([base, base])
    two[1, P.INDEX["G_SOL1"]] = 2.0
    two[1, P.INDEX["S0st_SOL"]] = 3.0
    c2 = jax.jit(P.to_control)(jnp.asarray(two))
    assert c2.G_SOL1.shape == (2,)
    assert np.asarray(c2.G_SOL1) == pytest.approx([0.948103 * 1.2, 2.4], rel=1e-6)
    assert np.asarray(c2.S0st[:, 9]) == pytest.approx([0.0290027, 0.03], rel=1e-6)
    with pytest.raises(ValueError):
        P.to_control(np.zeros(81))


def test_clip_raw() -> None:
    raw = P.default_raw()
    raw[P.INDEX["K_st"]] = 80.0
    raw[P.INDEX["l_clr"]] = 2.0
    clipped = np.asarray(P.clip_raw(jnp.asarray(np.stack([raw, P.default_raw()]))))
    assert clipped.shape == (2, 82)
    assert clipped[0, P.INDEX["K_st"]] == 50.0
    assert clipped[0, P.INDEX["l_clr"]] == pytest.approx(1.1)
    np.testing.assert_allclose(clipped[1], P.default_raw(), rtol=1e-6)


# --- JSON IO ------------------------------------------------------------------------------------------------


def test_json_round_trip_exact(tmp_path: Path) -> None:
    raw = P.default_raw() + np.random.default_rng(1).uniform(-0.3, 0.3, 82) / 3.0
    path = tmp_path / "p.json"
    P.save_json(path, raw, meta={"generation": 7})
    doc = json.loads(path.read_text())
    assert doc["format"] == "reflexjax-params-1" and doc["meta"] == {"generation": 7}
    assert list(doc["params"]) == list(P.NAMES) and "params_right" not in doc
    np.testing.assert_array_equal(P.load_json(path), raw)

    two = np.stack([raw, P.default_raw()])
    P.save_json(path, two)
    assert "params_right" in json.loads(path.read_text())
    loaded = P.load_json(path)
    assert loaded.shape == (2, 82)
    np.testing.assert_array_equal(loaded, two)


def test_load_bare_list(tmp_path: Path) -> None:
    raw = P.default_raw()
    np.testing.assert_array_equal(P.load_json(_write(tmp_path / "l.json", raw.tolist())), raw)
    both = P.load_json(_write(tmp_path / "l2.json", [raw.tolist(), raw.tolist()]))
    assert both.shape == (2, 82)


def test_shipped_file_format() -> None:
    path = Path(P.__file__).parent / "data" / "param_02cm.json"
    doc = json.loads(path.read_text())
    assert doc["format"] == "reflexjax-params-1"
    assert "param_02cm" in doc["meta"]["source"]
    np.testing.assert_array_equal(P.load_json(path), P.default_raw())


def test_load_rejects_wrong_count(tmp_path: Path) -> None:
    values = P.default_raw().tolist()[:81]
    _reject(_write(tmp_path / "short.json", values), "81 values, expected 82")
    params = dict(zip(P.NAMES, P.default_raw().tolist(), strict=True))
    del params["K_sw_f"]
    _reject(_write(tmp_path / "short2.json", {"params": params}), "81 values, expected 82", "K_sw_f")


def test_load_rejects_misspelt_name(tmp_path: Path) -> None:
    params = dict(zip(P.NAMES, P.default_raw().tolist(), strict=True))
    params["G_GLU_1"] = params.pop("G_GLU1")
    path = _write(tmp_path / "typo.json", {"params": params})
    _reject(path, "unknown parameter name 'G_GLU_1'", "did you mean 'G_GLU1'")


def test_load_rejects_nan_inf_and_non_numeric(tmp_path: Path) -> None:
    params = dict(zip(P.NAMES, P.default_raw().tolist(), strict=True))
    cases = ((float("nan"), "not finite"), (float("inf"), "not finite"), ("abc", "not a number"))
    for bad, fragment in cases:
        doc = {"format": "reflexjax-params-1", "params": {**params, "G_VAS1": bad}}
        path = tmp_path / "bad.json"
        path.write_text(json.dumps(doc))  # json writes NaN / Infinity literals
        _reject(path, "G_VAS1", fragment)


def test_load_rejects_out_of_bounds(tmp_path: Path) -> None:
    params = dict(zip(P.NAMES, P.default_raw().tolist(), strict=True))
    params["l_clr"] = 1.5
    _reject(_write(tmp_path / "oob.json", {"params": params}), "l_clr", "1.5", "bounds [0.6, 1.1]")
    params["l_clr"] = 1.0
    params["K_st"] = -60.0
    _reject(_write(tmp_path / "oob2.json", {"params": params}), "K_st", "-60", "[-50, 50]")


def test_float32_clipped_bounds_snap_for_saving(tmp_path: Path) -> None:
    """A set clipped onto a bound in float32 (l_clr = float32(1.1) > 1.1) is rejected by the strict bounds
    check (the turn_left final selection of session 5 failed on it); snap_to_bounds, which the optimiser's
    finish applies, saves it on the bound, and its float32 rounding is the value that was evaluated."""
    raw = P.default_raw()
    raw[P.INDEX["l_clr"]] = 2.0
    raw[P.INDEX["K_st"]] = -80.0
    clipped32 = np.asarray(P.clip_raw(jnp.asarray(raw, jnp.float32)))
    assert float(clipped32[P.INDEX["l_clr"]]) > 1.1
    with pytest.raises(UserError, match="l_clr"):
        P.save_json(tmp_path / "raw32.json", clipped32.astype(np.float64))
    P.save_json(tmp_path / "edge.json", P.snap_to_bounds(clipped32))
    back = P.load_json(tmp_path / "edge.json")
    assert back[P.INDEX["l_clr"]] == 1.1 and back[P.INDEX["K_st"]] == -50.0
    np.testing.assert_array_equal(back.astype(np.float32), clipped32)


def test_load_rejects_missing_file_and_invalid_json(tmp_path: Path) -> None:
    _reject(tmp_path / "nope.json", "not found")
    path = tmp_path / "broken.json"
    path.write_text('{"params": {"theta_tgt": 1.0,,}')
    _reject(path, "invalid JSON", "line 1")
    _reject(_write(tmp_path / "num.json", 3.0), "expected an object")
    _reject(_write(tmp_path / "fmt.json", {"format": "other-1", "params": {}}), "unsupported format")


# --- table --------------------------------------------------------------------------------------------------


def test_format_table() -> None:
    raw = P.default_raw()
    text = P.format_table(raw)
    lines = text.splitlines()
    for name in P.NAMES:
        assert any(f" {name} " in line for line in lines), name
    row48 = next(line for line in lines if " GL_GLU6 " in line)
    assert "-0.8629" in row48 and "swing" in row48 and "-0.564561" in row48
    row3 = next(line for line in lines if " cd_s " in line)
    assert "0.02528" in row3 and "°/m" in row3
    # groups appear in the order foot placement, stance, swing, transition
    order = [text.index(f" {n} ") for n in ("alpha0_s", "theta_tgt", "S0sw_HFL", "K_st")]
    assert order == sorted(order)
    two = np.stack([raw, raw])
    two[1, 0] = 5.0
    assert "raw R" in P.format_table(two)
    assert json.loads(P.format_table(raw, as_json=True))["params"]["theta_tgt"] == raw[0]


def test_sequence_round_trip_and_errors(tmp_path):
    """A [schedule] result stores its K sets as ``sequence`` (first set also as ``params``)."""
    from reflexjax.errors import UserError

    raw = P.default_raw()
    seq = np.stack([raw, np.asarray(P.clip_raw(raw * 1.1)), raw])
    f = tmp_path / "seq.json"
    P.save_json(f, seq, meta={"k": 1}, sequence=True)
    np.testing.assert_array_equal(P.load_sequence(f), seq)
    np.testing.assert_array_equal(P.load_json(f), raw)  # single-set readers see the first set
    np.testing.assert_array_equal(P.load_for(f, schedule=True), seq)
    plain = tmp_path / "plain.json"
    P.save_json(plain, raw)
    with pytest.raises(UserError, match="no 'sequence'"):
        P.load_sequence(plain)
    bad = seq.copy()
    bad[1, 0] = np.nan
    with pytest.raises(UserError, match=r"set 1\]"):
        P.save_json(tmp_path / "bad.json", bad, sequence=True)
