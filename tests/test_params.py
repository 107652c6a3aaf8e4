"""ariojax.params: the shipped defaults, the paper preset and the ablation rows, TOML overrides and their
errors, pytree structure."""

import dataclasses
import math
import tomllib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ariojax import params as P


SWITCHES_ON = dict(lat_comp=1.0, vel_ff=1.0, look_at=1.0, rep_closest_q=1.0, mask_always=1.0, rep_hold=1.0,
                   mem_on=1.0, lm_test=1.0, gap_level=1.0, dg_from_camera=1.0, ga_track=1.0, ga_abort=1.0,
                   regrasp=1.0, retreat=1.0, base_goal=1.0)


def test_defaults_are_the_shipped_planner():
    """The paper's constants where the shipped planner keeps them (V_m, gamma, d_g), replanning at 10 Hz,
    every 0/1 switch on."""
    p = P.PlannerParams()
    assert p.v_max == 0.25            # V_m = 25 cm/s
    assert p.gamma == 4.0
    assert p.d_g == 0.20              # grasp distance 20 cm
    assert p.pivot_blend == 1.0
    assert (p.dt_plan, p.alpha, p.dt_exec) == (0.1, 0.1, 0.12)
    assert (p.att_gain, p.yaw_weight, p.yaw_center, p.arm_rep) == (0.5, 0.3, 0.3, 0.3)
    for name, value in SWITCHES_ON.items():
        assert getattr(p, name) == value, name


def test_paper_preset_is_the_papers_reading():
    p = P.paper_params()
    assert p.v_max == 0.25 and p.gamma == 4.0 and p.d_g == 0.20
    assert p.dt_plan == 0.25 and p.dt_exec == 0.30 and p.alpha == 0.25    # replans ~0.25 s, executes ~0.3 s
    assert p.att_gain == 1.0 and p.yaw_weight == 1.0 and p.yaw_center == 0.0 and p.arm_rep == 0.0
    for name in SWITCHES_ON:
        assert getattr(p, name) == 0.0, name


def _paper_toml():
    return tomllib.loads((P.preset_dir() / "paper.toml").read_text())["planner"]


def test_paper_params_differ_from_the_defaults_only_where_paper_toml_says():
    """Read independently of load_params: every field named in paper.toml has its value there and every
    other field is the default's (and every key of the file is a PlannerParams field)."""
    table = _paper_toml()
    paper, default = P.paper_params(), P.PlannerParams()
    names = {f.name for f in dataclasses.fields(P.PlannerParams)}
    assert set(table) <= names
    for name in names:
        if name in table:
            assert getattr(paper, name) == pytest.approx(float(table[name])), name
        else:
            assert getattr(paper, name) == getattr(default, name), name


def test_ablation_rows_go_from_the_paper_to_the_defaults():
    """Row 0 is paper_params(); each row is the one above plus its own keys (nothing else changes); the last
    row equals PlannerParams() field for field."""
    rows = P.ablation_rows()
    raw = tomllib.loads((P.preset_dir() / "ablation.toml").read_text())["row"]
    assert len(rows) == len(raw) >= 2
    assert rows[0][2] == P.paper_params()
    for (name, _, above), (_, _, here), spec in zip(rows, rows[1:], raw[1:]):
        keys = set(spec) - {"name", "description"}
        assert keys, spec["name"]
        for f in dataclasses.fields(P.PlannerParams):
            want = float(spec[f.name]) if f.name in keys else getattr(above, f.name)
            assert getattr(here, f.name) == pytest.approx(want), (spec["name"], f.name)
    assert rows[-1][2] == P.PlannerParams()
    assert [r[0] for r in rows] == [r["name"] for r in raw]


def test_default_camera_is_the_ds325():
    c = P.CameraParams()
    assert (c.width, c.height) == (320, 240)
    assert (c.d_min, c.d_max) == (0.15, 1.0)
    assert c.fx == pytest.approx(160.0 / math.tan(math.radians(37.0)), abs=0.01)
    assert c.fy == pytest.approx(120.0 / math.tan(math.radians(29.0)), abs=0.01)
    assert (c.cx, c.cy) == (159.5, 119.5)
    half = P.camera_params(160, 120)
    assert (half.width, half.height) == (160, 120)
    assert half.fx == pytest.approx(c.fx / 2, rel=1e-3) and half.cx == 79.5


def test_every_leaf_default_lies_in_its_documented_range():
    for cls in (P.PlannerParams, P.CameraParams, P.RobotParams):
        for f in dataclasses.fields(cls):
            if "lo" in f.metadata:
                assert f.metadata["lo"] <= f.default <= f.metadata["hi"], (cls.__name__, f.name)


def test_toml_overrides_load(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text("[planner]\ngamma = 8\nv_max = 0.3\ncc_iters = 16\n")
    p = P.load_params(path)
    assert p.gamma == 8.0 and isinstance(p.gamma, float)
    assert p.v_max == 0.3 and p.cc_iters == 16
    assert p.d_g == P.PlannerParams().d_g                     # untouched keys keep defaults
    flat = tmp_path / "flat.toml"
    flat.write_text("alpha = 0.5\n")
    assert P.load_params(flat).alpha == 0.5
    assert P.load_params(None) == P.PlannerParams()


@pytest.mark.parametrize("text, words", [
    ("[planner]\ngama = 3\n", ["gama", "unknown"]),
    ("[planner]\ngamma = 500\n", ["gamma", "500", "range"]),
    ("[planner]\nv_max = -1\n", ["v_max", "range"]),
    ("[planner]\ngamma = 'four'\n", ["gamma", "number", "four"]),
    ("[planner]\ngamma = true\n", ["gamma", "number"]),
    ("[planner]\ncc_iters = 0\n", ["cc_iters", "positive integer"]),
    ("[planner]\ncc_iters = 2.5\n", ["cc_iters", "positive integer"]),
    ("[planner]\ngamma = 4\n[extra]\nx = 1\n", ["extra"]),
    ("gamma = = 4\n", ["not valid TOML"]),
])
def test_bad_overrides_name_the_key_and_the_file(tmp_path, text, words):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ValueError) as err:
        P.load_params(path)
    msg = str(err.value)
    assert str(path) in msg
    for w in words:
        assert w in msg


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        P.load_params(tmp_path / "nope.toml")


def test_params_to_toml_round_trip(tmp_path):
    p = P.replace(P.PlannerParams(), gamma=7.5, v_max=0.123456789, c_az=0.31, cc_iters=20, pivot_blend=0.0)
    path = tmp_path / "rt.toml"
    path.write_text(P.params_to_toml(p))
    assert P.load_params(path) == p


def test_numeric_fields_are_leaves_and_sizes_static():
    p = P.PlannerParams()
    leaves, treedef = jax.tree.flatten(p)
    numeric = [f.name for f in dataclasses.fields(p) if not f.metadata.get("static")]
    assert len(leaves) == len(numeric)
    assert "cc_iters" not in numeric
    c = P.CameraParams()
    c_leaves, c_def = jax.tree.flatten(c)
    assert len(c_leaves) == len([f for f in dataclasses.fields(c) if not f.metadata.get("static")])
    assert jax.tree.flatten(P.camera_params(160, 120))[1] != c_def     # the size is part of the structure


def test_planner_params_vmap_over_a_field():
    gammas = jnp.array([1.0, 2.0, 4.0])
    batch = P.replace(P.PlannerParams(), gamma=gammas)
    axes = P.replace(jax.tree.map(lambda _: None, P.PlannerParams()), gamma=0)
    out = jax.jit(jax.vmap(lambda p: p.gamma * p.v_max, in_axes=(axes,)))(batch)
    np.testing.assert_allclose(np.asarray(out), np.asarray(gammas) * 0.25)


def test_check_overrides_for_camera_and_robot_fields():
    assert P.check_overrides(P.CameraParams, {"d_max": 2.0}) == {"d_max": 2.0}
    with pytest.raises(ValueError, match="CameraParams.fx"):
        P.check_overrides(P.CameraParams, {"fx": 0.0}, "cam.toml")
    with pytest.raises(ValueError, match="track"):
        P.check_overrides(P.RobotParams, {"track": 10.0})


def test_tuned_preset_changes_only_the_searched_fields_within_their_ranges():
    """``--params tuned`` is the defaults except the fields of the search space it came from, each inside
    that space's range."""
    tuned, default = P.load_params("tuned"), P.PlannerParams()
    space = tomllib.loads((P.scenario_dir() / "spaces" / "outcomes_space.toml").read_text())["space"]
    for f in dataclasses.fields(P.PlannerParams):
        if f.name in space:
            lo, hi = space[f.name]["range"]
            assert lo <= getattr(tuned, f.name) <= hi, f.name
        else:
            assert getattr(tuned, f.name) == getattr(default, f.name), f.name
    assert sum(getattr(tuned, k) != getattr(default, k) for k in space) == len(space)
