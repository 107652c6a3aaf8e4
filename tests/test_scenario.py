"""Scenario families: schema validation messages, deterministic sampling, slot layout."""

import dataclasses
import glob
import math
from pathlib import Path
from typing import Any

import jax
import numpy as np
import pytest

from ariojax import scenario as sc
from ariojax.robot import load_robot_params

SHIPPED = sorted(Path(p).stem for p in glob.glob("scenarios/*.toml"))   # every shipped family (ario.xml aside)


@pytest.fixture(scope="module")
def robot():
    return load_robot_params()


def _base():
    return {"family": {"name": "t"}, "target": {"shape": "capsule", "size": [0.025, 0.06],
                                               "pos": [{"range": [0.6, 0.7]}, 0.0, 0.785]}}


def test_the_shipped_families_are_every_toml_in_scenarios():
    assert {"moving_target", "dynamic_obstacle", "gap", "wall_up", "static_target", "static_target_fixed",
            "left_right", "clutter", "target_lost", "side_sweep", "tune_known_optimum"} <= set(SHIPPED)
    assert not any(n.endswith("_family") for n in SHIPPED)


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_family_loads_for_sweep_and_run_by_name(name, robot, tmp_path):
    """``ariojax sweep NAME`` and ``ariojax run NAME`` parse, resolve and load every shipped file (a schema
    error in any of them fails here); its scene passes the host-side checks."""
    from ariojax.cli import build_parser
    from ariojax.sim.episode import load_scenario
    from ariojax.sim.scene import build_world
    from ariojax.sim.validate import validate_scenes

    args = build_parser().parse_args(["sweep", name, "--n", "2", "--out", str(tmp_path / "s")])
    fam = sc.load_families([sc.resolve_family_path(f) for f in args.families])[0]
    assert fam.name == name and fam.description
    args = build_parser().parse_args(["run", name, "--out", str(tmp_path / "r")])
    one = load_scenario(args.scenario, robot, args.seed)
    assert one.family == fam and one.spec == fam.scene_spec and one.config.horizon_s == fam.horizon_s
    assert (one.width, one.height) == (80, 60)
    validate_scenes(build_world(one.spec), one.scene)


@pytest.mark.parametrize("mutate, key, words", [
    (lambda d: d["target"].update(colour=[1, 0, 0]), "target.colour", "unknown key"),
    (lambda d: d.update(robots={}), "<top level>.robots", "unknown key"),
    (lambda d: d["target"].update(size="big"), "target.size", "expected a list"),
    (lambda d: d["target"].update(pos=[0.7, 0.0, "high"]), "target.pos[2]", "expected a number"),
    (lambda d: d["target"].update(pos=[{"range": [0.8, 0.6]}, 0.0, 0.7]), "target.pos[0]", "is empty"),
    (lambda d: d["target"].update(size=[-0.02, 0.06]), "target.size[0]", "outside the allowed range"),
    (lambda d: d["target"].update(shape="cylinder"), "target.shape", "unknown shape"),
    (lambda d: d["target"].update(size=[0.02, 0.06, 0.1]), "target.size", "expected 2 values"),
    (lambda d: d.update(sensor={"d_min": 1.2, "d_max": 1.0}), "sensor.d_min", "must stay below"),
    (lambda d: d.update(sensor={"drop_p": 1.5}), "sensor.drop_p", "outside the allowed range"),
    (lambda d: d.update(sensor={"delay_ticks": 1.5}), "sensor.delay_ticks", "must be an integer"),
    (lambda d: d["family"].update(horizon_s=-1.0), "family.horizon_s", "must be in"),
    (lambda d: d.pop("target"), "target", "missing"),
    (lambda d: d["target"].update(motion={"kind": "teleport"}), "target.motion.kind", "unknown motion"),
    (lambda d: d["target"].update(motion={"kind": "waypoints"}), "target.motion.waypoint_offsets", "needs"),
    (lambda d: d["target"].update(pos=[{"normal": [0.7, 0.1]}, 0.0, 0.7]), "target.pos[0]", "distribution"),
    (lambda d: d["target"].update(pos=[math.nan, 0.0, 0.7]), "target.pos[0]", "finite"),
    (lambda d: d.update(clutter={"count": 3}), "clutter.region", "missing"),
    (lambda d: d.update(episode={"width": 80}), "<top level>.episode", "unknown key"),
    (lambda d: d.update(extra={}), "<top level>.extra", "unknown key"),
    (lambda d: d.update(sensor={"drop": 0.1}), "sensor.drop", "unknown key"),
    (lambda d: d["family"].update(horizon_s=math.inf), "family.horizon_s", "must be finite"),
    (lambda d: d.update(timing={"cmd_latency": 5.0}), "timing.cmd_latency", "outside the allowed range"),
    (lambda d: d.update(success={"cmd_latency": 0.1}), "success.cmd_latency", "unknown key"),
    (lambda d: d.update(success={"lift_height": 0.0}), "success.lift_height", "outside the allowed range"),
    (lambda d: d["target"].update(motion={"kind": "line", "delta": [0.1, "x", 0.0]}), "target.motion.delta[1]",
     "expected a number, got 'x'"),
])
def test_malformed_family_messages(mutate, key, words):
    data = _base()
    mutate(data)
    with pytest.raises(ValueError) as e:
        sc.family_from_mapping(data, "bad.toml")
    msg = str(e.value)
    assert msg.startswith("bad.toml: "), msg
    assert key in msg and words in msg, msg


def test_load_family_file_errors(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        sc.load_family(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[target\nshape = 1")
    with pytest.raises(ValueError, match=r"bad\.toml: not valid TOML"):
        sc.load_family(bad)


def test_sampling_is_deterministic_and_seed_dependent(robot):
    fam = sc.load_family("scenarios/clutter.toml")
    a = sc.sample(fam, sc.family_key(0, fam), 64, robot)   # (64: test_clutter_count_and_keep_out's program)
    b = sc.sample(fam, sc.family_key(0, fam), 64, robot)
    c = sc.sample(fam, sc.family_key(1, fam), 64, robot)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert not np.allclose(np.asarray(a.target.path.p0), np.asarray(c.target.path.p0))


def test_chunked_sampling_equals_unchunked(robot):
    fam = sc.load_family("scenarios/moving_target.toml")
    key = sc.family_key(3, fam)
    whole = sc.sample(fam, key, 5, robot)
    parts = [sc.sample(fam, key, 2, robot, start=0), sc.sample(fam, key, 3, robot, start=2)]
    for w, p0, p1 in zip(jax.tree.leaves(whole), *[jax.tree.leaves(p) for p in parts]):
        np.testing.assert_array_equal(np.asarray(w), np.concatenate([np.asarray(p0), np.asarray(p1)]))


def test_ranges_are_respected(robot):
    fam = sc.load_family("scenarios/moving_target.toml")
    s = sc.sample(fam, sc.family_key(0, fam), 64, robot)
    p0 = np.asarray(s.target.path.p0)
    assert np.all((p0[:, 0] >= 0.66) & (p0[:, 0] <= 0.72)) and np.all(np.abs(p0[:, 1]) <= 0.08)
    delta = np.asarray(s.target.path.p1) - p0
    assert np.all((delta[:, 0] >= 0.15) & (delta[:, 0] <= 0.30))
    assert np.all(np.asarray(s.target.path.kind) == 1)  # line


def test_relative_obstacles_and_choice(robot):
    fam = sc.load_family("scenarios/dynamic_obstacle.toml")
    s = sc.sample(fam, sc.family_key(0, fam), 32, robot)
    cup = np.asarray(s.obstacles.path.p0[:, 0]) - np.asarray(s.target.path.p0)
    assert set(np.round(cup[:, 1].astype(np.float64), 4)) == {-0.13, 0.13}
    assert np.all(np.abs(cup[:, 2] + 0.02) < 1e-6)


def test_clutter_count_and_keep_out(robot):
    fam = sc.load_family("scenarios/clutter.toml")
    s = sc.sample(fam, sc.family_key(0, fam), 64, robot)
    active = np.asarray(s.obstacles.active)
    counts = active.sum(axis=1)
    assert counts.min() <= 2 and counts.max() >= 10
    pos = np.asarray(s.obstacles.path.p0)
    tgt = np.asarray(s.target.path.p0)
    size = np.asarray(s.obstacles.size)
    d = np.linalg.norm(pos[..., :2] - tgt[:, None, :2], axis=-1)
    assert np.all(d[active] > 0.08 + 0.019)
    assert np.all(pos[~active][:, 2] < -10)  # inactive slots are parked
    assert size.shape == (64, 12, 3)


def test_merged_layout_holds_every_family(robot):
    fams = [sc.load_family(f"scenarios/{n}.toml") for n in ("gap", "dynamic_obstacle", "clutter")]
    spec = sc.merged_spec(fams)
    assert spec.obstacle_shapes.count("box") == 4 and spec.obstacle_shapes.count("capsule") == 4
    s = sc.sample(fams[0], sc.family_key(0, fams[0]), 2, robot, spec=spec)
    active = np.asarray(s.obstacles.active)
    assert active.shape == (2, spec.n_obstacles) and active.sum(axis=1).tolist() == [2, 2]
    slots = [spec.obstacle_shapes[j] for j in np.flatnonzero(active[0])]
    assert slots == ["box", "box"]
    with pytest.raises(ValueError, match="no free"):
        sc.slot_layout(fams[2], sc.merged_spec(fams[:1]))


def test_draw_vecs_equals_one_draw_per_path():
    """The vectorised draw of many paths gives exactly the numbers of drawing each path alone."""
    ds = (sc.Dist("range", (0.6, 0.9)), sc.Dist("fixed", (0.75,)), sc.Dist("choice", (1.0, 2.0, 5.0)),
          sc.Dist("randint", (0.0, 4.0)), sc.Dist("range", (-0.3, 0.3)))
    key = jax.random.PRNGKey(11)
    paths = [f"clutter[3].pos.try{t}" for t in range(8)]
    got = np.asarray(jax.jit(lambda k: sc.draw_vecs(k, paths, ds))(key))
    want = np.stack([np.asarray(sc.draw_vec(key, p, ds)) for p in paths])
    assert got.shape == (8, 5)
    np.testing.assert_array_equal(got, want)
    assert len(np.unique(got[:, 0])) == 8            # eight different streams


def test_sampling_compiles_once_per_family_and_size(robot):
    """New keys, offsets and any size up to SAMPLE_BLOCK reuse one executable; a size's scenes are the first
    scenes of a larger draw (scene i depends on its index alone)."""
    fam = sc.load_family("scenarios/dynamic_obstacle.toml")
    big = sc.sample(fam, sc.family_key(0, fam), 3, robot)
    fn = sc._sampler(fam, None)
    before = fn._cache_size()
    for seed, start, n in ((1, 0, 3), (2, 5, 1), (0, 7, sc.SAMPLE_BLOCK), (0, 0, 2)):
        s = sc.sample(fam, sc.family_key(seed, fam), n, robot, start=start)
        assert jax.tree.leaves(s)[0].shape[0] == n
    assert sc._sampler(fam, None) is fn and before >= 1       # the executable the draws used
    assert fn._cache_size() == before             # (other tests may have drawn other sizes)
    for x, y in zip(jax.tree.leaves(s), jax.tree.leaves(big)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y)[:2])


def test_a_sensor_field_is_declared_once(robot, monkeypatch):
    """One ``scene_leaf`` line declares a sensor field: the family schema (default, range, integer), the
    host-side checks and the sweep's columns follow it, and the other fields' samples stay the same."""
    from ariojax import sweep
    from ariojax.params import pytree_dataclass
    from ariojax.sim import scene as sim_scene
    from ariojax.sim.validate import check_scalars

    fam_data = dict(_base(), sensor={"noise_k": {"range": [0.0, 0.01]}, "glare_p": {"range": [0.1, 0.2]}})
    before = sc.sample(sc.family_from_mapping(_base() | {"sensor": {"noise_k": {"range": [0.0, 0.01]}}}, "a.toml"),
                       jax.random.PRNGKey(0), 4, robot)

    @pytree_dataclass
    class GlareSensor(sim_scene.Sensor):
        glare_p: Any = sim_scene.scene_leaf(0.0, 0.0, 0.5, "probability of a glare frame")

    monkeypatch.setattr(sim_scene, "Sensor", GlareSensor)
    assert sim_scene.make_sensor().glare_p == 0.0 and sim_scene.make_sensor(glare_p=0.3).glare_p.dtype == np.float32
    fam = sc.family_from_mapping(fam_data, "g.toml")
    assert dict(fam.scalars)["sensor.glare_p"] == sc.Dist("range", (0.1, 0.2))
    assert dict(sc.family_from_mapping(_base(), "d.toml").scalars)["sensor.glare_p"] == sc.Dist("fixed", (0.0,))
    with pytest.raises(ValueError, match=r"g\.toml: sensor\.glare_p: 0\.9 is outside the allowed range \[0\.0, 0\.5\]"):
        sc.family_from_mapping(dict(_base(), sensor={"glare_p": 0.9}), "g.toml")
    with pytest.raises(ValueError, match=r"sensor\.glare: unknown key \(value 0\.1; allowed: .*glare_p"):
        sc.family_from_mapping(dict(_base(), sensor={"glare": 0.1}), "g.toml")
    scenes = sc.sample(fam, jax.random.PRNGKey(0), 4, robot)
    glare = np.asarray(scenes.sensor.glare_p)
    assert np.all((glare >= 0.1) & (glare <= 0.2)) and len(set(glare.tolist())) == 4
    np.testing.assert_array_equal(np.asarray(scenes.sensor.noise_k), np.asarray(before.sensor.noise_k))
    np.testing.assert_array_equal(np.asarray(scenes.target.path.p0), np.asarray(before.target.path.p0))
    np.testing.assert_array_equal(sweep.scene_columns(scenes)["s_glare_p"], glare)
    one = jax.tree.map(lambda x: x[0], scenes)
    check_scalars(one, "scene")
    with pytest.raises(ValueError, match=r"scene\.sensor\.glare_p = 0\.75 outside \[0\.0, 0\.5\]"):
        check_scalars(dataclasses.replace(one, sensor=sim_scene.make_sensor(glare_p=0.75)), "scene")


def test_scalar_declarations_drive_schema_checks_and_columns(robot):
    """The declared scalars (ariojax.sim.scene.scalar_fields) are the family file's [sensor], [timing] and
    [success] keys with their defaults, and the sweep's ``s_`` columns are those marked as columns."""
    from ariojax import sweep
    from ariojax.sim.scene import scalar_fields

    decls = {f.key: f for f in scalar_fields()}
    assert {"sensor.noise_k", "sensor.drop_p", "sensor.uv_noise_px", "sensor.miss_p", "sensor.delay_ticks",
            "sensor.d_min", "sensor.d_max", "timing.cmd_latency", "success.lift_height"} == set(decls)
    assert set(sc.scalar_tables()) == {"sensor", "timing", "success"}
    fam = sc.family_from_mapping(_base(), "t.toml")
    assert dict(fam.scalars) == {k: sc.Dist("fixed", (float(f.default),)) for k, f in decls.items()}
    scenes = sc.sample(fam, jax.random.PRNGKey(0), 2, robot)
    assert scenes.sensor.delay_ticks.dtype == np.int32 and float(scenes.lift_height[0]) == pytest.approx(0.05)
    cols = [c for c in sweep.scene_columns(scenes) if c.startswith("s_") and c[2:] in {f.name for f in decls.values()}]
    assert cols == ["s_noise_k", "s_drop_p", "s_uv_noise_px", "s_miss_p", "s_delay_ticks"]   # the columns' order


def test_every_probe_family_loads_samples_and_validates(robot):
    """The held-out probes of scenarios/probes/ (docs/outcomes.md) load by path as one sweep would: one merged
    scene model, two scenes of each, every scene through the host-side checks."""
    import jax

    from ariojax.sim.scene import build_world
    from ariojax.sim.validate import validate_scenes

    paths = sorted(glob.glob("scenarios/probes/*.toml"))
    assert len(paths) >= 18
    fams = sc.load_families(paths)
    assert len({f.name for f in fams}) == len(fams) and all(f.description.startswith("Probe: ") for f in fams)
    spec = sc.merged_spec(fams)
    world = build_world(spec)
    for fam in fams:
        validate_scenes(world, sc.sample(fam, jax.random.PRNGKey(0), 2, robot, spec=spec), name=fam.name)
