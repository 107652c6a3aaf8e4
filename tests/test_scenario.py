"""Scenario families: schema validation messages, deterministic sampling, slot layout."""

import glob
import math

import jax
import numpy as np
import pytest

from ariojax import scenario as sc
from ariojax.robot import load_robot_params

FAMILIES = sorted(glob.glob("scenarios/*.toml"))


@pytest.fixture(scope="module")
def robot():
    return load_robot_params()


def _base():
    return {"family": {"name": "t"}, "target": {"shape": "capsule", "size": [0.025, 0.06],
                                               "pos": [{"range": [0.6, 0.7]}, 0.0, 0.785]}}


def test_every_shipped_family_parses():
    names = set()
    for path in FAMILIES:
        if path.endswith("ario.xml"):
            continue
        try:
            fam = sc.load_family(path)
        except ValueError as e:
            if "unknown key" in str(e) and "episode" in str(e):
                continue  # a fixed single-scenario file of another schema
            raise
        names.add(fam.name)
    assert {"moving_target", "dynamic_obstacle", "gap", "wall_up", "static_target", "left_right",
            "clutter", "target_lost"} <= names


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
    a = sc.sample(fam, sc.family_key(0, fam), 6, robot)
    b = sc.sample(fam, sc.family_key(0, fam), 6, robot)
    c = sc.sample(fam, sc.family_key(1, fam), 6, robot)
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
    fam = sc.load_family("scenarios/dynamic_obstacle.toml")
    sc.sample(fam, sc.family_key(0, fam), 3, robot)
    fn = sc._sampler(fam, None)
    before = fn._cache_size()
    for seed, start in ((1, 0), (2, 5), (0, 7)):     # new keys and offsets: no new executable
        sc.sample(fam, sc.family_key(seed, fam), 3, robot, start=start)
    assert sc._sampler(fam, None) is fn and before >= 1       # the executable the draws used
    assert fn._cache_size() == before             # (other tests may have drawn other sizes)
