"""Parameter search (ariojax.tune, ariojax.search_space).

Cheap tests first: the search-space schema and its errors, the grid, the objectives against
hand-derived values, and the grid/Optuna drivers (batched ask/tell, resume) on an analytic objective
whose optimum is known. Then the MJX tests, which share one compiled batched rollout at 16x12:
the batched cross product equals one sweep per parameter set bit for bit, and on
scenarios/tune_known_optimum.toml a grid over the ellipsoid's lateral semi-axes (the oracle of the
region) and an Optuna search both land in the known region.
"""

import dataclasses
import math

import numpy as np
import pandas as pd
import pytest

from ariojax import search_space as ss
from ariojax import tune
from ariojax.params import PlannerParams, load_params, paper_params, replace


def _space(text, tmp_path, name="space.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


# ----------------------------------------------------------------------------- search space

def test_space_parses_ranges_log_choices_ties(tmp_path):
    p = _space("""
        [space]
        gamma = {range = [1.0, 16.0], log = true, points = 5}
        d_e = {range = [0.05, 0.25]}
        c_ax = {choice = [0.06, 0.1]}
        c_ay = {same_as = "c_ax"}
        [grid]
        points = 4
    """, tmp_path)
    s = ss.load_space(p)
    assert s.names == ("gamma", "d_e", "c_ax") and s.ties == (("c_ay", "c_ax"),)
    np.testing.assert_allclose(s.dims[0].grid(), [1, 2, 4, 8, 16])          # geometric
    np.testing.assert_allclose(s.dims[1].grid(), [0.05, 0.05 + 0.2 / 3, 0.05 + 0.4 / 3, 0.25])
    pts = ss.grid_points(s)
    assert len(pts) == s.grid_size == 5 * 4 * 2
    assert pts[0] == {"gamma": 1.0, "d_e": 0.05, "c_ax": 0.06} and pts[1]["c_ax"] == 0.1   # row-major
    assert len({tuple(sorted(q.items())) for q in pts}) == 40
    p2 = ss.apply(s, PlannerParams(), pts[-1])
    assert (p2.gamma, p2.d_e, p2.c_ax, p2.c_ay, p2.c_az) == (16.0, 0.25, 0.1, 0.1, PlannerParams().c_az)
    with pytest.raises(ValueError, match="outside the space"):
        ss.apply(s, PlannerParams(), {"gamma": 20.0, "d_e": 0.1, "c_ax": 0.06})


@pytest.mark.parametrize("entry, match", [
    ("gama = {range = [1.0, 8.0]}", r"space\.gama: unknown PlannerParams field 'gama'"),
    ("gamma = {range = [8.0, 2.0]}", r"space\.gamma\.range: range \[8\.0, 2\.0\] is empty"),
    ("gamma = {range = [4.0, 4.0]}", r"space\.gamma\.range: range \[4\.0, 4\.0\] is empty"),
    ("gamma = {range = [0.1, 8.0]}", r"space\.gamma\.range: lower bound 0\.1 is outside the field's documented range \[0\.5, 50\.0\]"),
    ("d_g = {choice = [0.2, 0.9]}", r"space\.d_g\.choice: value 0\.9 is outside"),
    ("d_g = {choice = []}", r"space\.d_g\.choice: needs a non-empty list"),
    ("pivot_blend = {range = [0.0, 1.0], log = true}", r"a log range needs lo > 0"),
    ("cc_iters = {choice = [16, 32]}", r"space\.cc_iters: a static field"),
    ("dt_plan = {range = [0.2, 0.3]}", r"space\.dt_plan: cannot be searched"),
    ("gamma = {range = [1.0, 8.0], step = 1}", r"space\.gamma\.step: unknown key"),
    ("gamma = 4.0", r"space\.gamma: expected a table"),
    ("c_ay = {same_as = \"c_ax\"}", r"space\.c_ay\.same_as: 'c_ax' is not a searched range"),
])
def test_bad_space_fails_naming_file_key_value(tmp_path, entry, match):
    p = _space(f"[space]\n{entry}\n", tmp_path, "bad_space.toml")
    with pytest.raises(ValueError, match=match) as e:
        ss.load_space(p)
    assert str(e.value).startswith(f"{p}: ")


def test_space_file_level_errors(tmp_path):
    with pytest.raises(ValueError, match="missing or empty"):
        ss.load_space(_space("[grid]\npoints = 3\n", tmp_path))
    with pytest.raises(ValueError, match=r"spaces: unknown table"):
        ss.load_space(_space("[spaces]\ngamma = {range = [1.0, 2.0]}\n", tmp_path))
    with pytest.raises(ValueError, match="not found"):
        ss.load_space(tmp_path / "nope.toml")


def test_shipped_default_space_loads():
    s = ss.load_space(tune.default_space_path())
    assert {"gamma", "v_max", "d_g", "d_side", "d_e", "c_ax", "c_az", "lm_angle", "pivot_blend"} <= set(s.names)
    assert dict(s.ties) == {"c_ay": "c_ax"}


def test_stack_params_batches_leaves():
    ps = [PlannerParams(gamma=g) for g in (2.0, 4.0, 8.0)]
    st = ss.stack_params(ps)
    assert st.gamma.shape == (3,) and st.gamma.dtype == np.float32 and st.cc_iters == 48
    np.testing.assert_array_equal(st.gamma, [2, 4, 8])
    np.testing.assert_array_equal(st.v_max, np.float32([0.25] * 3))
    with pytest.raises(ValueError, match="static fields"):
        ss.stack_params([PlannerParams(), PlannerParams(cc_iters=8)])


# ----------------------------------------------------------------------------- objectives

def test_trial_objectives_hand_derived():
    m = {"success": np.array([[1, 0, 1, 0], [0, 0, 0, 0]], bool),
         "t_grasp": np.array([[2.0, -1, 4.0, -1], [-1, -1, -1, -1]]),
         "gripper_contact": np.array([[0, 1, 0, 0], [1, 1, 0, 0]], bool),
         "robot_contact": np.array([[0, 1, 0, 1], [0, 0, 0, 0]], bool),
         "min_clearance": np.array([[0.02, -0.01, 0.9, 100.0], [0.1, 0.2, 0.3, 0.4]]),
         "escapes_triggered": np.array([[0, 2, 0, 0], [1, 1, 1, 1]]),
         "clean_success": np.array([[1, 0, 0, 0], [0, 0, 0, 0]], bool)}
    fam = np.array(["a", "a", "b", "b"])
    o = tune.trial_objectives(m, fam, np.array([10.0, 10.0, 20.0, 20.0]))
    np.testing.assert_allclose(o["success"], [0.5, 0.0])
    np.testing.assert_allclose(o["clean_success"], [0.25, 0.0])
    np.testing.assert_allclose(o["clean_success_a"], [0.5, 0.0])
    np.testing.assert_allclose(o["clean_success_b"], [0.0, 0.0])
    np.testing.assert_allclose(o["collision"], [0.5, 0.5])
    np.testing.assert_allclose(o["time"], [(2 + 10 + 4 + 20) / 4, (10 + 10 + 20 + 20) / 4])
    np.testing.assert_allclose(o["clearance"], [(0.02 - 0.01 + 0.5 + 0.5) / 4, 0.25])
    np.testing.assert_allclose(o["t_grasp_median_s"][0], 3.0)
    assert np.isnan(o["t_grasp_median_s"][1])
    np.testing.assert_allclose(o["success_a"], [0.5, 0.0])
    np.testing.assert_allclose(o["success_b"], [0.5, 0.0])
    np.testing.assert_allclose(o["clearance_min_m"], [-0.01, 0.1])
    w = dict(tune.parse_weights("success=1, collision=-2"))
    assert w == {"clean_success": 0.0, "success": 1.0, "collision": -2.0, "time": 0.0, "clearance": 0.0}
    np.testing.assert_allclose(tune.score(o, w), [0.5 - 1.0, -1.0])


@pytest.mark.parametrize("text, match", [("succes=1", "unknown objective 'succes'"), ("success", "NAME=WEIGHT"),
                                         ("success=x", "must be a number"), ("success=0", "non-zero")])
def test_bad_weights(text, match):
    with pytest.raises(ValueError, match=match):
        tune.parse_weights(text)


def test_pareto_mask_against_brute_force():
    rng = np.random.default_rng(0)
    v = rng.integers(0, 5, size=(60, 2)).astype(float)
    got = tune.pareto_mask(v, [True, False])
    for i in range(len(v)):
        dominated = any((v[j, 0] >= v[i, 0]) and (v[j, 1] <= v[i, 1]) and
                        ((v[j, 0] > v[i, 0]) or (v[j, 1] < v[i, 1])) for j in range(len(v)))
        assert got[i] == (not dominated)


# ----------------------------------------------------------------------------- drivers on an analytic objective

GAMMA_OPT, DE_OPT = 6.0, 0.15


def _analytic_rows(calls):
    """Objectives of a known landscape: success peaks at gamma = 6, d_e = 0.15; records every call."""
    def rows(params, numbers):
        calls.append(list(numbers))
        g = np.array([float(p.gamma) for p in params])
        de = np.array([float(p.d_e) for p in params])
        succ = np.exp(-((np.log(g) - math.log(GAMMA_OPT)) / 0.4) ** 2 - ((de - DE_OPT) / 0.05) ** 2)
        df = pd.DataFrame({"trial": numbers, "p_gamma": g, "p_d_e": de, "success": succ, "clean_success": succ,
                           "collision": 1 / (1 + g), "time": 5 + g, "clearance": 0.01 * g})
        df["score"] = df.success
        return df
    return rows


def _drive(tmp_path, name, trials=24, batch=4, stop=None, sampler="tpe", multi=False, calls=None):
    space = ss.space_from_mapping({"space": {"gamma": {"range": [1.0, 16.0], "log": True},
                                             "d_e": {"range": [0.05, 0.25]}}}, "analytic")
    out = tmp_path / name
    (out / "chunks").mkdir(parents=True, exist_ok=True)
    calls = [] if calls is None else calls
    done = tune.run_optuna(space, PlannerParams(), _analytic_rows(calls), out, batch, trials, sampler, 3,
                           multi, stop_after_batches=stop)
    return done, out, calls


def test_optuna_batched_ask_tell_finds_the_known_optimum(tmp_path):
    done, out, calls = _drive(tmp_path, "a", trials=32)
    assert done and [len(c) for c in calls] == [4] * 8        # 8 batches of 4 trials, each one call
    df = tune.gather_trials(out)
    assert df.trial.tolist() == list(range(32))
    best = tune.best_trial(df)
    assert abs(math.log(best.p_gamma / GAMMA_OPT)) < math.log(1.5) and abs(best.p_d_e - DE_OPT) < 0.04
    # the later (model-based) batches beat the random start-up trials
    assert df.success.iloc[16:].mean() > df.success.iloc[:8].mean()


def test_optuna_resume_equals_uninterrupted_and_skips_finished(tmp_path):
    _, out_a, _ = _drive(tmp_path, "full")
    done, out_b, calls = _drive(tmp_path, "cut", stop=2)
    assert not done and calls == [[0, 1, 2, 3], [4, 5, 6, 7]]
    done, _, calls2 = _drive(tmp_path, "cut")
    assert done and calls2[0] == [8, 9, 10, 11] and len(calls2) == 4      # finished batches not redone
    pd.testing.assert_frame_equal(tune.gather_trials(out_a), tune.gather_trials(out_b))
    # a larger --trials extends the finished study
    done, _, calls3 = _drive(tmp_path, "cut", trials=28)
    assert done and calls3 == [[24, 25, 26, 27]]


def test_optuna_trials_asked_but_not_told_are_evaluated_first(tmp_path):
    _, out_a, _ = _drive(tmp_path, "full")
    calls = []
    rows = _analytic_rows(calls)

    def crash_on_third(params, numbers):
        if len(calls) == 2:
            raise KeyboardInterrupt
        return rows(params, numbers)

    space = ss.space_from_mapping({"space": {"gamma": {"range": [1.0, 16.0], "log": True},
                                             "d_e": {"range": [0.05, 0.25]}}}, "analytic")
    out = tmp_path / "crash"
    (out / "chunks").mkdir(parents=True)
    with pytest.raises(KeyboardInterrupt):
        tune.run_optuna(space, PlannerParams(), crash_on_third, out, 4, 24, "tpe", 3, False)
    done, _, calls2 = _drive(tmp_path, "crash")
    assert done and calls2[0] == [8, 9, 10, 11]       # the RUNNING trials, with the params they were asked with
    pd.testing.assert_frame_equal(tune.gather_trials(out_a), tune.gather_trials(out))


@pytest.mark.parametrize("sampler", ["random", "nsga2"])
def test_optuna_multi_objective_samplers(tmp_path, sampler):
    done, out, calls = _drive(tmp_path, sampler, trials=12, batch=6, sampler=sampler, multi=True)
    assert done and [len(c) for c in calls] == [6, 6]
    study = tune.open_study(out, sampler, 3, 6, True)
    assert [d.name for d in study.directions] == ["MAXIMIZE", "MINIMIZE", "MINIMIZE", "MAXIMIZE"]
    t = study.trials[0]
    row = tune.gather_trials(out).iloc[0]
    assert t.values == [row.clean_success, row.collision, row.time, row.clearance]


def test_cmaes_scalar_only():
    with pytest.raises(ValueError, match="cmaes optimises one objective"):
        tune.TuneConfig(families=("x.toml",), n=1, space="s.toml", trials=4, sampler="cmaes")


def test_grid_driver_batches_and_resumes(tmp_path):
    space = ss.space_from_mapping({"space": {"gamma": {"range": [1.0, 16.0], "log": True, "points": 5},
                                             "d_e": {"choice": [0.1, 0.15]}}}, "analytic")
    out = tmp_path / "g"
    (out / "chunks").mkdir(parents=True)
    calls = []
    assert not tune.run_grid(space, PlannerParams(), _analytic_rows(calls), out, 4, None, stop_after_batches=1)
    assert tune.run_grid(space, PlannerParams(), _analytic_rows(calls), out, 4, None)
    assert calls == [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9]]
    df = tune.gather_trials(out)
    np.testing.assert_allclose(df.p_gamma, np.repeat([1, 2, 4, 8, 16], 2))
    best = tune.best_trial(df)
    assert (best.p_gamma, best.p_d_e) == (8.0, 0.15)     # the grid point nearest the optimum (6, 0.15)
    with pytest.raises(ValueError, match="the grid has 10 points, more than --trials 6"):
        tune.run_grid(space, PlannerParams(), _analytic_rows([]), out, 4, 6)


def test_a_shared_study_in_an_rdb_storage_spans_workers(tmp_path):
    """Two workers (hosts: each its own run directory) share one study in a SQLite database file: the
    trials complete are counted over both, a worker's interrupted trials are finished by that worker only,
    and every trial's row is in the study, whoever evaluated it."""
    import sqlite3

    from optuna.trial import TrialState

    space = ss.space_from_mapping({"space": {"gamma": {"range": [1.0, 16.0], "log": True},
                                             "d_e": {"range": [0.05, 0.25]}}}, "analytic")
    db = tmp_path / "study.db"
    url = f"sqlite:///{db}"
    outs = {w: tmp_path / w for w in "AB"}
    for o in outs.values():
        (o / "chunks").mkdir(parents=True)
    calls = {"A": [], "B": []}

    def drive(w, rows=None, stop=None):
        return tune.run_optuna(space, PlannerParams(), rows or _analytic_rows(calls[w]), outs[w], 4, 12, "tpe", 3,
                               False, stop_after_batches=stop, storage=url, name="shared", worker=w)

    assert not drive("A", stop=1)                                  # A: one batch

    def killed(params, numbers):                                   # A dies in its second batch (asked, never told)
        raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        drive("A", rows=killed)
    assert drive("B")                                              # B: on to 12 complete, A's 4 left alone
    assert calls["B"] == [[8, 9, 10, 11], [12, 13, 14, 15]]
    study = tune.open_study(outs["A"], "tpe", 3, 4, False, url, "shared")
    running = study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
    assert [t.number for t in running] == [4, 5, 6, 7] and {t.user_attrs[tune.WORKER_ATTR] for t in running} == {"A"}
    assert drive("A")                                              # A back: finishes its own trials, nothing more
    assert calls["A"] == [[0, 1, 2, 3], [4, 5, 6, 7]]
    rows = tune.study_rows(study)
    assert rows.trial.tolist() == list(range(16))
    np.testing.assert_allclose(rows.success, _analytic_rows([])([replace_params(g, d) for g, d in
                                                                 zip(rows.p_gamma, rows.p_d_e)], rows.trial).success)
    with sqlite3.connect(db) as con:                               # a real database file
        assert con.execute("select count(*) from trials where state = 'COMPLETE'").fetchone() == (16,)
    with pytest.raises(ValueError, match="--storage nosuchdb://x: cannot open the study database"):
        tune.rdb_storage("nosuchdb://x")
    assert tune.hide_password("postgresql://me:secret@db.example/ariojax") == "postgresql://me:***@db.example/ariojax"
    with pytest.raises(ValueError, match="--storage: a shared study needs --strategy optuna"):
        tune.TuneConfig(families=("x.toml",), n=1, space="s.toml", strategy="grid", storage=url)


def test_run_tune_with_storage_reports_every_workers_trials(tmp_path):
    """``run_tune`` with ``storage``: two run directories, one study (named from the configuration), and the
    second worker's table and best parameters cover the first one's trials too (a stand-in evaluator)."""
    fam = tmp_path / "fam.toml"
    fam.write_text("# stand-in family file (only its digest is used here)\n")
    space = _space("[space]\ngamma = {range = [1.0, 16.0], log = true}\n", tmp_path)
    n_scenes = 2

    def evaluate(params):
        g = np.array([float(p.gamma) for p in params])[:, None] * np.ones((1, n_scenes))
        return {"success": np.abs(np.log(g / GAMMA_OPT)) < 0.3, "gripper_contact": g > 12, "robot_contact": g < 0,
                "t_grasp": 5.0 + g, "min_clearance": 0.01 * g, "escapes_triggered": np.zeros_like(g)}
    setup = tune.EvalSetup(groups=(), family=np.array(["fam"] * n_scenes), horizon=np.full(n_scenes, 10.0))
    url = f"sqlite:///{tmp_path / 'shared.db'}"
    cfg = tune.TuneConfig(families=(str(fam),), n=n_scenes, space=str(space), trials=8, batch=4, storage=url)
    kw = dict(progress=False, log=lambda s: None, evaluator=(evaluate, setup, 8))
    assert tune.run_tune(cfg, tmp_path / "a", stop_after_batches=1, **kw) is None
    df = tune.run_tune(cfg, tmp_path / "b", **kw)
    assert df.trial.tolist() == list(range(8))                       # A's 4 and B's 4
    assert pd.read_parquet(tmp_path / "b" / "trials.parquet").trial.tolist() == list(range(8))
    assert sum(len(pd.read_parquet(c)) for c in (tmp_path / "b" / "chunks").glob("trials-*.parquet")) == 4   # its own
    manifest = pd.read_json(tmp_path / "b" / "manifest.json", typ="series")
    assert manifest["config"]["storage"] == url
    best = tune.best_trial(df)
    assert load_params(tmp_path / "b" / "best_params.toml").gamma == pytest.approx(best.p_gamma)
    assert tune.study_name({"a": 1}) == tune.study_name({"a": 1}) != tune.study_name({"a": 2})


def replace_params(gamma, d_e):
    return replace(PlannerParams(), gamma=float(gamma), d_e=float(d_e))


def test_report_heatmap_and_pareto_on_a_two_dimensional_search(tmp_path):
    """Scattered (Optuna) trials are binned for the heatmap; the grid's own values are kept."""
    _, out, _ = _drive(tmp_path, "rep", trials=16)
    df = tune.gather_trials(out)
    df = df.assign(t_grasp_median_s=df.time, escapes=0.0, episodes=4)
    space = ss.space_from_mapping({"space": {"gamma": {"range": [1.0, 16.0], "log": True},
                                             "d_e": {"range": [0.05, 0.25]}}}, "analytic")
    h = tune.heatmap_table(df, space, "gamma", "d_e", bins=4)
    assert h.shape[0] <= 4 and h.shape[1] <= 4 and np.nanmax(h.to_numpy()) <= 1.0
    # bin means by hand: log-spaced gamma bins, linear d_e bins
    ge, de = np.geomspace(1, 16, 5), np.linspace(0.05, 0.25, 5)
    gi = np.clip(np.searchsorted(ge, df.p_gamma, side="right") - 1, 0, 3)
    di = np.clip(np.searchsorted(de, df.p_d_e, side="right") - 1, 0, 3)
    for (a, b), grp in df.groupby([gi, di]):
        gx, dy = round(float(np.sqrt(ge[a] * ge[a + 1])), 6), round(float(0.5 * (de[b] + de[b + 1])), 6)
        assert h.loc[dy, gx] == pytest.approx(grp.success.mean())
    grid = pd.DataFrame({"p_gamma": [1.0, 1.0, 4.0, 4.0], "p_d_e": [0.1, 0.2, 0.1, 0.2],
                         "clean_success": [0, 0.5, 1, 0.25]})
    g = tune.heatmap_table(grid, space, "gamma", "d_e")
    assert g.loc[0.2, 1.0] == 0.5 and g.loc[0.1, 4.0] == 1.0
    assert tune.heatmap_axes(space) == ("gamma", "d_e")
    with pytest.raises(ValueError, match="not a searched dimension"):
        tune.heatmap_axes(space, "v_max")
    cfg = tune.TuneConfig(families=("analytic.toml",), n=4, space="analytic", strategy="optuna", trials=16)
    base = df.iloc[0].copy()
    tune.tune_report(df, base, space, out, cfg)
    assert (out / "success_heatmap.png").stat().st_size > 0 and (out / "pareto.png").stat().st_size > 0
    assert "gamma x d_e" in (out / "report.md").read_text()


# ----------------------------------------------------------------------------- MJX: batched evaluation and the known optimum
#
# scenarios/tune_known_optimum.toml: a bottle sliding at 1.5 cm/s; d_g too small -> the target drops
# below the camera's 0.15 m minimum range before the grasp phase (never grasped); d_g too large -> the
# grasp point is fixed early and the open-loop approach closes beside the slid bottle (missed). Both
# effects are those of the paper's reading (the grasp point fixed once, approached open-loop), so these
# tests search around the paper preset (BASE); the shipped planner tracks the grasp point instead.

KNOWN = "scenarios/tune_known_optimum.toml"
W, H, HORIZON, N_SCENES, CHUNK = 40, 30, 5.0, 4, 12
CHEAP = (0.05, 0.09, 0.3)                 # too small, inside the region, too large
GRID = (0.05, 0.07, 0.09, 0.12, 0.15, 0.2, 0.3)
# where the grid (the oracle) must put the best region: above 0.075 m (0.15 - 0.10 + 0.025, the range
# limit), below the d_g whose open-loop approach (0.25 s latency + d_g / V_m at 0.25 m/s) lets the bottle
# slide past the jaws' 1.5 cm clearance: 0.19 m, more where the closing jaws centre the bottle
REGION = (0.06, 0.25)
TOL = 0.25                                # success within TOL of the grid's best: one scene of 4
SEARCH_TRIALS, SEARCH_BATCH = 12, 6
BASE = paper_params()


def _dg(v):
    return replace(BASE, d_g=float(v))


def _write_space(path, text):
    path.write_text(text)
    return path


def _cfg(space, strategy="grid", **kw):
    return tune.TuneConfig(families=(KNOWN,), n=N_SCENES, space=str(space), strategy=strategy, width=W, height=H,
                           horizon_s=HORIZON, chunk=CHUNK, **kw)


@pytest.fixture(scope="module")
def spaces(tmp_path_factory):
    d = tmp_path_factory.mktemp("spaces")
    return {"cheap": _write_space(d / "cheap.toml", f"[space]\nd_g = {{choice = {list(CHEAP)}}}\n"),
            "grid": _write_space(d / "grid.toml", f"[space]\nd_g = {{choice = {list(GRID)}}}\n"),
            "search": _write_space(d / "search.toml", "[space]\nd_g = {range = [0.05, 0.4], log = true}\n")}


@pytest.fixture(scope="module")
def evaluator(spaces):
    """One evaluator (one compiled batched rollout, 12 episodes a call) for every MJX test of this file."""
    return tune.make_evaluator(_cfg(spaces["cheap"]), BASE, log=lambda s: None)


@pytest.fixture(scope="module")
def cheap_metrics(evaluator):
    evaluate, setup, _ = evaluator
    return evaluate([_dg(v) for v in CHEAP]), setup


@pytest.mark.slow   # the known-optimum family's own compiled rollout (5 s episodes)
def test_batched_trials_equal_separate_evaluations(cheap_metrics, evaluator):
    """A trial's episodes do not depend on the other trials of its batch nor on its slot: K sets together
    == the set alone, bit for bit (same compiled runner)."""
    evaluate, _, _ = evaluator
    m, _ = cheap_metrics
    assert m["success"].shape == (len(CHEAP), N_SCENES)
    alone = evaluate([_dg(CHEAP[1])])        # another slot, other trials around it
    for col, arr in m.items():
        np.testing.assert_array_equal(alone[col][0], arr[1], err_msg=col)
    # the parameter sets really behave differently on these scenes (the comparison is not vacuous)
    assert len({tuple(m["success"][k]) + tuple(m["final_mode"][k]) for k in range(len(CHEAP))}) == len(CHEAP)


DISCRETE = ("success", "t_grasp", "attached", "ever_attached", "gripper_contact", "robot_contact", "table_contact",
            "t_first_contact", "escapes_triggered", "escapes_resolved", "final_mode", "frames_found", "sanitized",
            "contact_cap_substeps", "clean_success", "contact_before_grasp", "contact_after_grasp")


@pytest.mark.slow
def test_batched_trials_equal_one_sweep_per_parameter_set(cheap_metrics, tmp_path):
    """K parameter sets in one batched call == K sweeps (run_sweep, which runs the same batched program, at
    the same chunk size, with its parameter set repeated): every outcome identical."""
    from ariojax.sweep import SweepConfig, run_sweep

    m, _ = cheap_metrics
    cfg = SweepConfig(families=(KNOWN,), n=N_SCENES, seed=0, width=W, height=H, chunk=CHUNK, horizon_s=HORIZON)
    for k, v in enumerate(CHEAP):
        df = run_sweep(cfg, tmp_path / f"sweep{k}", _dg(v), progress=False, log=lambda s: None)
        assert np.allclose(df.p_d_g, v) and set(DISCRETE) | {"path_length", "min_clearance",
                                                             "min_gripper_clearance"} == set(m)
        for col, arr in m.items():
            if col in DISCRETE:
                np.testing.assert_array_equal(df[col].to_numpy(), arr[k], err_msg=f"{col} of d_g = {v}")
            else:
                np.testing.assert_allclose(df[col].to_numpy(), arr[k], rtol=1e-5, atol=1e-6,
                                           err_msg=f"{col} of d_g = {v}")


# test_sweep.py's families, size and horizon: the sweep there compiles the program this test runs (both
# files share a worker, tests/conftest.py), so the default run compiles it once
SWEEP_FAMS = ("scenarios/static_target.toml", "scenarios/gap.toml")


def test_a_batch_of_trials_equals_a_sweep_of_each(spaces, tmp_path):
    """Two parameter sets in one evaluator call (make_evaluator, episodes of both sets in one chunk) give
    each set's sweep rows (run_sweep), bit for bit, and the sets really differ on these scenes."""
    from ariojax.sweep import SweepConfig, run_sweep

    base = PlannerParams()
    sets = [base, replace(base, gamma=float(base.gamma) * 0.25, v_max=float(base.v_max) * 0.5)]
    cfg = tune.TuneConfig(families=SWEEP_FAMS, n=4, space=str(spaces["cheap"]), strategy="grid", width=8, height=6,
                          horizon_s=1.0, chunk=2)
    evaluate, setup, chunk = tune.make_evaluator(cfg, base, log=lambda s: None)
    assert chunk == 2
    m = evaluate(sets)
    assert m["success"].shape == (2, 8)
    for k, p in enumerate(sets):
        df = run_sweep(SweepConfig(families=SWEEP_FAMS, n=4, seed=0, width=8, height=6, chunk=2, horizon_s=1.0),
                       tmp_path / f"s{k}", p, progress=False, log=lambda s: None)
        assert df.family.tolist() == setup.family.tolist()
        for col, arr in m.items():
            np.testing.assert_array_equal(df[col].to_numpy(), arr[k], err_msg=f"{col} of set {k}")
    assert not all(np.array_equal(m[c][0], m[c][1]) for c in ("path_length", "min_clearance", "t_grasp"))


@pytest.mark.slow   # the known-optimum family's own compiled rollout (5 s episodes)
def test_known_optimum_mechanisms(cheap_metrics):
    """The cheap variant of the oracle: d_g too small never grasps (target lost), inside the region every
    episode succeeds without collision, too large grasps beside the target."""
    from ariojax.planner.types import Mode

    m, setup = cheap_metrics
    o = tune.trial_objectives(m, setup.family, setup.horizon)
    np.testing.assert_array_equal(o["collision"], 0.0)
    assert o["success"][0] == 0.0 and np.all(m["final_mode"][0] <= Mode.APPROACH)       # never reached d_g
    assert o["success"][1] == 1.0
    missed = ~m["success"][2] & (m["final_mode"][2] == Mode.GRASPED)                     # closed, but beside it
    assert o["success"][2] < 1.0 and missed.any()
    assert o["time"][1] < o["time"][2] < HORIZON


@pytest.fixture(scope="module")
def cheap_run(evaluator, spaces, tmp_path_factory):
    """The cheap grid run with run_tune: (run directory, trial table)."""
    out = tmp_path_factory.mktemp("cheap") / "t"
    return out, tune.run_tune(_cfg(spaces["cheap"]), out, BASE, progress=False, log=lambda s: None, evaluator=evaluator)


@pytest.mark.slow   # the known-optimum family's own compiled rollout (5 s episodes)
def test_run_tune_outputs_and_resume(evaluator, spaces, cheap_run, cheap_metrics):
    out, df = cheap_run
    cfg = _cfg(spaces["cheap"])
    m, setup = cheap_metrics
    np.testing.assert_allclose(df.success, tune.trial_objectives(m, setup.family, setup.horizon)["success"])
    np.testing.assert_allclose(df.p_d_g, CHEAP)
    best = tune.best_trial(df)
    assert best.p_d_g == 0.09
    p = load_params(out / "best_params.toml")                          # --params accepts it
    assert p == ss.apply(ss.load_space(spaces["cheap"]), BASE, {"d_g": 0.09})
    for f in ("trials.parquet", "report.md", "success_heatmap.png", "pareto.png", "manifest.json"):
        assert (out / f).stat().st_size > 0
    assert "Pareto front" in (out / "report.md").read_text()
    base = pd.read_parquet(out / "chunks" / "baseline-00000.parquet")
    assert base.trial.tolist() == [-1] and base.p_d_g.iloc[0] == pytest.approx(0.2)
    mtimes = {q: q.stat().st_mtime_ns for q in (out / "chunks").glob("*.parquet")}
    calls = []

    def counting(params):
        calls.append(len(params))
        return evaluator[0](params)

    df2 = tune.run_tune(cfg, out, BASE, progress=False, log=lambda s: None, evaluator=(counting,) + evaluator[1:])
    assert calls == [] and mtimes == {q: q.stat().st_mtime_ns for q in (out / "chunks").glob("*.parquet")}
    pd.testing.assert_frame_equal(df, df2)
    with pytest.raises(ValueError, match="another configuration"):
        tune.run_tune(dataclasses.replace(cfg, seed=1), out, BASE, progress=False, log=lambda s: None, evaluator=evaluator)


@pytest.mark.slow   # the known-optimum family's own compiled rollout (5 s episodes)
def test_api_doc_tune_example(cheap_run, cheap_metrics, tmp_path, capsys):
    """docs/api.md's search example runs as written and gives this file's cheap grid: it is the same search
    (family, space file, resolution, horizon, scenes, chunk), so with that run's directory in its place
    the example resumes it (its manifest is accepted, every batch is found done) and writes the report."""
    import shutil

    import docblocks

    m, setup = cheap_metrics
    shutil.copytree(cheap_run[0], tmp_path / "runs" / "api-tune")
    ns = docblocks.run(["tune"], tmp_path)
    pd.testing.assert_frame_equal(ns["trials"], cheap_run[1])
    np.testing.assert_allclose(ns["trials"].success, tune.trial_objectives(m, setup.family, setup.horizon)["success"])
    best = tune.best_trial(cheap_run[1]).p_d_g
    assert ns["best"].p_d_g == best and f"best d_g = {best}" in capsys.readouterr().out


@pytest.fixture(scope="module")
def grid_run(evaluator, spaces, tmp_path_factory):
    out = tmp_path_factory.mktemp("grid")
    df = tune.run_tune(_cfg(spaces["grid"]), out, BASE, progress=False, log=lambda s: None, evaluator=evaluator)
    print(df[["trial", "p_d_g", "success", "collision", "time"]].to_string())
    return out, df


def _region(grid):
    """The oracle's region: grid points within TOL of the best success, and the failing points around it."""
    best = grid.success.max()
    ok = grid[(grid.success >= best - TOL) & (grid.collision == 0.0)].p_d_g
    lo = max((v for v in grid.p_d_g if v < ok.min()), default=None)
    hi = min((v for v in grid.p_d_g if v > ok.max()), default=None)
    return best, ok, lo, hi


@pytest.mark.slow
def test_grid_oracle_of_the_known_optimum(grid_run):
    """The full grid over d_g (the oracle): near-full success in one contiguous region inside REGION,
    failures on both sides (no grasp at all below it, misses above it)."""
    _, df = grid_run
    assert df.p_d_g.tolist() == list(GRID)
    best, ok, lo, hi = _region(df)
    assert best == 1.0 and len(ok) >= 2, df[["p_d_g", "success", "collision"]]
    assert REGION[0] <= ok.min() <= ok.max() <= REGION[1], ok.tolist()
    assert set(ok) == set(df.p_d_g[(df.p_d_g >= ok.min()) & (df.p_d_g <= ok.max())])      # contiguous
    assert lo is not None and hi is not None
    assert df.success[df.p_d_g <= lo].max() < best - TOL and df.success[df.p_d_g >= hi].max() < best - TOL
    assert df.success.iloc[0] == 0.0


@pytest.mark.slow
def test_optuna_search_lands_in_the_known_region(grid_run, evaluator, spaces, tmp_path):
    """TPE with batched ask/tell on the continuous log range finds a d_g between the grid's bracketing failures."""
    _, grid = grid_run
    best_grid, _, lo, hi = _region(grid)
    cfg = _cfg(spaces["search"], strategy="optuna", sampler="tpe", trials=SEARCH_TRIALS, batch=SEARCH_BATCH,
               objective=tune.parse_weights("success=1,collision=-1,time=-0.01"))
    df = tune.run_tune(cfg, tmp_path / "search", BASE, progress=False, log=lambda s: None, evaluator=evaluator)
    assert len(df) == SEARCH_TRIALS
    best = tune.best_trial(df)
    assert best.success >= best_grid - TOL and best.collision == 0.0
    assert lo < best.p_d_g < hi, (lo, best.p_d_g, hi)


def test_cli_tune_refuses_a_bad_space_before_compiling(tmp_path, capsys, monkeypatch):
    import jax

    from ariojax import cli

    monkeypatch.setenv("ARIOJAX_CACHE", jax.config.jax_compilation_cache_dir)   # keep the session's cache
    bad = _space("[space]\ngamma = {range = [8.0, 2.0]}\n", tmp_path, "bad.toml")
    rc = cli.main(["tune", KNOWN, "--n", "1", "--strategy", "grid", "--space", str(bad), "--out", str(tmp_path / "o")])
    assert rc == 2
    err = capsys.readouterr().err
    assert f"{bad}: space.gamma.range: range [8.0, 2.0] is empty" in err
    assert not (tmp_path / "o").exists()
