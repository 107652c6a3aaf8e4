"""Parameters as data: frozen dataclass pytrees.

Numeric fields are pytree *leaves* (so a batch of parameter sets can be ``jax.vmap``-ed, as the
parameter search does); image sizes and loop bounds are *static* metadata (they fix shapes).

Every scalar leaf carries its documented range in the field metadata (``lo``, ``hi``); TOML overrides
are checked against it on the host (:func:`load_overrides`), never inside jit.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any, Mapping

import jax
import numpy as np


def pytree_dataclass(cls):
    """Frozen dataclass registered as a JAX pytree (fields with ``static=True`` metadata are static)."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    return jax.tree_util.register_dataclass(cls)


def static_field(default, doc: str = ""):
    """A static (shape-fixing, non-traced) dataclass field."""
    return dataclasses.field(default=default, metadata=dict(static=True, doc=doc))


def leaf(default, lo: float = -math.inf, hi: float = math.inf, doc: str = ""):
    """A traced scalar leaf with its documented range [lo, hi]."""
    return dataclasses.field(default=default, metadata=dict(lo=lo, hi=hi, doc=doc))


def array_field(doc: str = ""):
    """A traced array leaf without default (filled by a loader)."""
    return dataclasses.field(metadata=dict(doc=doc))


def replace(obj, **changes):
    """``dataclasses.replace`` for our frozen pytrees."""
    return dataclasses.replace(obj, **changes)


@pytree_dataclass
class CameraParams:
    """Pinhole depth camera (OpenCV optical frame: x right, y down, z forward).

    Defaults: SoftKinetic DS325, depth 320x240, ~74 x 58 degrees field of view, valid 0.15-1.0 m;
    colour 640x480 registered to depth by ``color_scale`` and ``color_offset_uv``.
    """

    width: int = static_field(320, "depth image width in pixels")
    height: int = static_field(240, "depth image height in pixels")
    fx: float = leaf(212.33, 1.0, 1e5, "focal length x, px")
    fy: float = leaf(216.49, 1.0, 1e5, "focal length y, px")
    cx: float = leaf(159.5, -1e5, 1e5, "principal point x, px")
    cy: float = leaf(119.5, -1e5, 1e5, "principal point y, px")
    d_min: float = leaf(0.15, 0.0, 100.0, "nearest valid depth, m")
    d_max: float = leaf(1.0, 0.0, 100.0, "farthest valid depth, m")
    color_scale: float = leaf(2.0, 0.1, 10.0, "colour px per depth px")
    color_offset_u: float = leaf(0.0, -1e4, 1e4, "colour u offset, colour px")
    color_offset_v: float = leaf(0.0, -1e4, 1e4, "colour v offset, colour px")


def camera_params(width: int = 320, height: int = 240, hfov_deg: float = 74.0,
                  vfov_deg: float = 58.0, **overrides) -> CameraParams:
    """A pinhole camera of the given resolution and field of view (DS325 defaults)."""
    fx = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    fy = (height / 2.0) / math.tan(math.radians(vfov_deg) / 2.0)
    return CameraParams(width=width, height=height, fx=fx, fy=fy, cx=(width - 1) / 2.0,
                        cy=(height - 1) / 2.0, **overrides)


@pytree_dataclass
class PlannerParams:
    """The local planner's tunable numbers.

    The defaults are the shipped planner (docs/outcomes.md shows what each departure from the paper buys);
    ``scenarios/params/paper.toml`` (``paper_params()``) holds the paper's literal readings: V_m 0.25 m/s,
    gamma 4, d_g 0.20 m, replanning every 0.25 s, every switch below at its paper value.
    """

    # Sec. III-A / III-B
    v_max: float = leaf(0.25, 0.01, 2.0, "V_m: maximum admissible gripper speed, m/s")
    look_at: float = leaf(1.0, 0.0, 1.0, "theta_T of S_att_rot: 0 the measured surface tilt (the paper), 1 the "
                          "target's bearing (the camera turns onto the target)")
    omega_max: float = leaf(1.0, 0.05, 5.0, "maximum gripper angular speed, rad/s")
    gamma: float = leaf(4.0, 0.5, 50.0, "shape factor of eq (5)")
    alpha: float = leaf(0.1, 0.0, 2.0, "latency of eq (3) (prediction horizon), s")
    dt_plan: float = leaf(0.1, 0.01, 2.0, "planner period, s")
    dt_exec: float = leaf(0.12, 0.01, 2.0, "execution time of one command, s")
    c_ax: float = leaf(0.08, 0.01, 1.0, "semi-axis of ellipsoid C along camera x, m")
    c_ay: float = leaf(0.08, 0.01, 1.0, "semi-axis of ellipsoid C along camera y, m")
    c_az: float = leaf(0.20, 0.01, 2.0, "semi-axis of ellipsoid C along camera z, m")
    mask_always: float = leaf(1.0, 0.0, 1.0, "repulsion leaves out the target's mask: 0 only when the target is "
                              "found (the paper), 1 whenever there is a mask (a missed detection is not an obstacle)")
    rep_closest_q: float = leaf(1.0, 0.0, 1.0, "eq (6)'s closest point: 0 Euclidean (|o - e|), 1 C-normalised "
                                "(smallest sum(((o - e)_i / a_i)^2))")
    rep_hold: float = leaf(1.0, 0.0, 1.0, "share of V_att's part toward an obstacle that the repulsion cancels "
                           "(in proportion to |V_repf|, fully at V_m / 2)")
    arm_rep: float = leaf(0.3, 0.0, 1.0, "gain (0: off) of the repulsion of remembered obstacle points near the "
                          "arm's links (upper arm, forearm, wrist), applied at E")
    arm_radius: float = leaf(0.035, 0.0, 0.2, "radius of the arm's links for arm_rep, m")
    arm_margin: float = leaf(0.06, 0.001, 0.5, "clearance below which a link is repelled (arm_rep), m")
    pivot_blend: float = leaf(1.0, 0.0, 1.0, "pivot rotation blend (0 disables the pivot)")
    # Sec. III-C escape
    lm_angle: float = leaf(0.35, 0.01, 1.57, "local-minimum test: max angle of V_repf to -z, rad")
    lm_min_px: float = leaf(20.0, 0.0, 1e6, "local-minimum test: min obstacle pixels in front of T")
    d_side: float = leaf(0.25, 0.01, 2.0, "threshold d on the side distances, m")
    d_e: float = leaf(0.12, 0.01, 1.0, "threshold d_e on the top distance, m")
    gap_margin: float = leaf(0.01, 0.0, 0.2, "clearance added to the gripper width for a gap, m")
    gap_window: float = leaf(0.5, 0.05, 1.0, "half-size of the gap window, fraction of width")
    lm_test: float = leaf(1.0, 0.0, 1.0, "local-minimum test: 0 the paper's (V_repf near -z, opposing V_attf); "
                          "1 the corridor from E to the target is blocked (support surface excluded)")
    lm_min_area: float = leaf(2e-4, 0.0, 1.0, "lm_test = 1: blocked corridor area that is a local minimum, m^2")
    c_gx: float = leaf(0.065, 0.005, 0.5, "gripper footprint half width along the jaw axis (camera x), with "
                       "margin, m")
    c_gy: float = leaf(0.045, 0.005, 0.5, "gripper footprint half thickness (camera y), with margin, m")
    v_escape: float = leaf(2.0, 0.01, 2.0, "speed limit of the UP / LEFT / RIGHT escape, m/s (also <= v_max)")
    gap_level: float = leaf(1.0, 0.0, 1.0, "lm_test = 1: a ROTATE escape also levels the approach axis (the arm "
                            "then crosses the gap near the gripper's height)")
    rot_pass: float = leaf(0.02, -0.5, 1.0, "lm_test = 1: the gap's orientation is held until the camera (the "
                           "back of the palm) is this far past the nearest blocking point, horizontally along "
                           "the approach (the obstacle's thickness), m")
    clear_hold_s: float = leaf(1.5, 0.0, 10.0, "lm_test = 1: an UP / LEFT / RIGHT escape lasts until the corridor "
                               "has been clear this long, s")
    escape_hold_s: float = leaf(3.0, 0.0, 10.0, "time an escape action is held once chosen, s")
    mem_on: float = leaf(1.0, 0.0, 1.0, "1: obstacle points the camera can no longer show (too near, out of view, "
                         "or the view blocked after the grasp) are remembered for repulsion and the corridor")
    mem_hold_s: float = leaf(10.0, 0.0, 60.0, "a remembered obstacle point is kept at most this long, s")
    # decision / base
    d_g: float = leaf(0.20, 0.05, 0.6, "grasp distance d_g, m")
    dg_from_camera: float = leaf(1.0, 0.0, 1.0, "1: |D(T, E)| < d_g is measured from the camera (E_D at depth 0), "
                                 "0: from the gripper centre E")
    grasp_aim: float = leaf(0.9, 0.0, 1.0, "0: the grasp point is the target point closest to E (the paper); "
                            "a > 0: on the line of sight through the target's centre, a times its measured "
                            "width beyond its median depth (0.5: the axis of a round object)")
    ga_track: float = leaf(1.0, 0.0, 1.0, "1: the grasp point follows the target while it is seen in "
                           "GRASP_APPROACH; 0: fixed on entering it")
    aim_level: float = leaf(1.0, 0.0, 1.0, "1: the grasp_aim offset runs along the line of sight's horizontal "
                            "direction (the axis of an upright target seen from above); 0: along the line of sight")
    track_whole: float = leaf(1.0, 0.0, 1.0, "1: with ga_track the grasp point is measured again only while the "
                              "target is measured whole: its mask clear of the image border and its depth valid "
                              "(a blob cut by the frame or the camera's minimum range is off); 0: whenever seen")
    ga_max_speed: float = leaf(0.06, 0.0, 10.0, "GRASP_APPROACH starts only while the estimated target speed "
                               "|T_v| is at most this, m/s (10: no limit)")
    ga_abort: float = leaf(1.0, 0.0, 1.0, "1: GRASP_APPROACH is abandoned when the target leaves the view or "
                           "after ga_timeout_s; 0: it is only left by grasping")
    ga_timeout_s: float = leaf(4.0, 0.1, 60.0, "longest grasp approach before it is abandoned (with ga_abort), s")
    ga_leave: float = leaf(0.04, 0.001, 10.0, "GRASP_APPROACH (with ga_abort) is abandoned when the seen target's "
                           "centre is this far sideways from the grasp point, m (10: never)")
    regrasp: float = leaf(1.0, 0.0, 1.0, "1: a target still seen beyond the gripper after the jaws closed is a "
                          "missed grasp: the jaws open and the approach resumes; 0: GRASPED is final")
    att_gain: float = leaf(0.5, 0.05, 1.0, "share of the remaining displacement commanded per planner period")
    vel_ff: float = leaf(1.0, 0.0, 1.0, "feed-forward of the estimated target velocity T_v (eq 2) in the "
                         "approach commands (1: a moving target is followed without lag)")
    lat_comp: float = leaf(1.0, 0.0, 1.0, "1: the displacement the previous command still makes during the "
                           "latency alpha is subtracted before the gain (a one-step predictor)")
    lost_retrace: float = leaf(1.0, 0.0, 1.0, "1: a target lost in GRASP_APPROACH is searched for only after "
                               "the gripper has gone back along its recorded approach path; 0: SEARCH at once")
    grasp_tol: float = leaf(0.02, 0.001, 0.2, "open-loop grasp approach tolerance, m")
    grasp_rot_tol: float = leaf(0.3, 0.01, 3.2, "with lm_test = 1 the jaws close only with the wrist this near "
                                "the grasp orientation, rad")
    ga_clear: float = leaf(0.0, 0.0, 2.0, "grasp-approach guard: GRASP_APPROACH is entered only when the "
                           "closest obstacle point of C is at least ga_clear |D(T, E)| from E "
                           "(0 disables the guard)")
    retreat: float = leaf(1.0, 0.0, 1.0, "after the grasp, 1: lift by lift_height, then back along the recorded "
                          "approach path, then P_ext if given; 0: P_ext if given, else lift 0.15 m then home")
    lift_height: float = leaf(0.08, 0.0, 0.5, "lift above the grasp point before the retreat (retreat = 1), m")
    path_step: float = leaf(0.03, 0.005, 0.5, "spacing of the recorded approach path's waypoints, m")
    path_tol: float = leaf(0.03, 0.001, 0.2, "a retreat waypoint counts as reached within this distance, m")
    search_turn: float = leaf(1.0, 0.0, 1.0, "SEARCH without P_ext, 1: the home pose turned toward where the "
                              "target was last measured (once it has been); 0: the home pose at the current base yaw "
                              "(the paper)")
    base_goal: float = leaf(1.0, 0.0, 1.0, "1: the base drives toward the goal (predicted target, P_ext); "
                            "0: toward E + V_p dt_plan (the paper)")
    workspace_radius: float = leaf(0.55, 0.1, 2.0, "arm workspace radius on the xy-plane, m")
    k_base: float = leaf(1.0, 0.0, 20.0, "base speed per metre beyond the workspace, 1/s")
    # control
    yaw_weight: float = leaf(0.3, 0.01, 1.0, "weight of the gripper's yaw rate (about B0's z) in eq (11)'s task "
                             "(1: the paper's J^+ V_p)")
    yaw_center: float = leaf(0.3, 0.0, 10.0, "weight of keeping the shoulder yaw centred in eq (11)'s least "
                             "squares (0: the paper's J^+ V_p)")
    dls_lambda: float = leaf(0.05, 0.0, 1.0, "maximum damping of damped least squares")
    dls_w0: float = leaf(0.005, 1e-8, 1.0, "manipulability below which damping starts")
    # static loop bounds
    cc_iters: int = static_field(48, "iteration bound of the connected-component labelling")
    cc_grid: int = static_field(40, "width of the coarse grid of the gap labelling: cells of "
                                "max(1, W // cc_grid) px (8 at 320x240, 4 at 160x120, 2 at 80x60)")


@pytree_dataclass
class RobotParams:
    """ARIO's numbers, filled from ``scenarios/ario.xml`` by :func:`ariojax.robot.load_robot_params`.

    The chain has 6 revolute joints q = [base yaw, shoulder yaw, shoulder pitch, elbow pitch,
    wrist pitch, wrist roll]. Body i is placed at ``body_pos[i]``/``body_quat[i]`` (wxyz) in its
    parent and rotates about ``joint_axis[i]`` (body frame) at its origin. Frame B0 is the base
    centre with the odometry frame's axes (z up); the planner's "base frame" is B0.

    Shapes: body_pos (6, 3), body_quat (6, 4), joint_axis (6, 3), grip_pos/cam_pos (3,),
    grip_quat/cam_quat (4,) in the last body (camera in the OpenCV optical convention),
    e_cam (3,) gripper centre in the camera frame, q_min/q_max/qdot_max/q_home (6,),
    arm_mount (3,) shoulder position in B0 at q = 0.
    """

    body_pos: Any = array_field()
    body_quat: Any = array_field()
    joint_axis: Any = array_field()
    grip_pos: Any = array_field()
    grip_quat: Any = array_field()
    cam_pos: Any = array_field()
    cam_quat: Any = array_field()
    e_cam: Any = array_field()
    q_min: Any = array_field()
    q_max: Any = array_field()
    qdot_max: Any = array_field()
    q_home: Any = array_field()
    arm_mount: Any = array_field()
    wheel_radius: float = leaf(0.08, 0.01, 1.0, "wheel radius, m")
    track: float = leaf(0.40, 0.05, 2.0, "wheel track, m")
    v_base_max: float = leaf(0.3, 0.0, 3.0, "maximum base forward speed, m/s")
    gripper_width: float = leaf(0.08, 0.0, 0.5, "gripper open width, m")


# ----------------------------------------------------------------------------- TOML overrides

def _scalar_fields(cls) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(cls) if "lo" in f.metadata or f.metadata.get("static")}


def check_overrides(cls, overrides: Mapping[str, Any], source: str = "<overrides>") -> dict:
    """Validate a flat mapping of overrides for ``cls``; raise ``ValueError`` naming key and value."""
    fields = _scalar_fields(cls)
    clean = {}
    for key, value in overrides.items():
        if key not in fields:
            known = ", ".join(sorted(fields))
            raise ValueError(f"{source}: unknown {cls.__name__} key {key!r} (known: {known})")
        meta = fields[key].metadata
        if meta.get("static"):
            if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
                raise ValueError(f"{source}: {cls.__name__}.{key} must be a positive integer, got {value!r}")
            clean[key] = value
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{source}: {cls.__name__}.{key} must be a number, got {value!r}")
        value = float(value)
        lo, hi = meta["lo"], meta["hi"]
        if not (np.isfinite(value) and lo <= value <= hi):
            raise ValueError(f"{source}: {cls.__name__}.{key} = {value!r} is outside its range [{lo}, {hi}]")
        clean[key] = value
    return clean


def params_from_mapping(data: Mapping[str, Any], source: str = "<overrides>",
                        base: PlannerParams | None = None) -> PlannerParams:
    """PlannerParams from a mapping; accepts a top-level ``[planner]`` table or flat keys."""
    if "planner" in data and isinstance(data["planner"], Mapping):
        extra = set(data) - {"planner"}
        if extra:
            raise ValueError(f"{source}: unknown top-level table(s) {sorted(extra)}; expected [planner]")
        data = data["planner"]
    clean = check_overrides(PlannerParams, data, source)
    p = replace(base or PlannerParams(), **clean)
    validate_planner_params(p, source)
    return p


def read_toml(path: str | Path, what: str) -> dict:
    """A TOML file as a dict; ``ValueError`` "<path>: <what> file not found" / "not valid TOML"."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: {what} file not found") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: not valid TOML: {e}") from None


def scenario_dir() -> Path:
    """The shipped ``scenarios/`` folder (family files, ario.xml, params/, spaces/): the installed
    ``ariojax.scenarios`` package (built from the repository's ``scenarios/``), else that repository folder."""
    import importlib.util

    try:
        spec = importlib.util.find_spec("ariojax.scenarios")
    except ModuleNotFoundError:    # (a source tree without the installed package)
        spec = None
    if spec is not None and spec.submodule_search_locations:
        for loc in spec.submodule_search_locations:
            if (Path(loc) / "ario.xml").exists():
                return Path(loc)
    return Path(__file__).resolve().parent.parent / "scenarios"


def preset_dir() -> Path:
    """Where the shipped parameter presets live (``scenarios/params/``)."""
    return scenario_dir() / "params"


def resolve_shipped(name: str | Path, folder: Path, what: str, shipped: str, hidden: tuple[str, ...] = ()) -> Path:
    """``name`` as a path when it is one (exists or ends in .toml), else ``folder / name.toml``; an unknown
    name is a ValueError listing the shipped names (``what`` file, ``shipped``: e.g. "parameter", "preset")."""
    p = Path(name)
    if p.exists() or p.suffix == ".toml":
        return p
    cand = folder / f"{name}.toml"
    if cand.exists():
        return cand
    known = sorted(x.stem for x in folder.glob("*.toml") if x.stem not in hidden)
    raise ValueError(f"{name}: no such {what} file, and not a shipped {shipped} (known: {', '.join(known)})")


def resolve_params_path(name: str | Path) -> Path:
    """A parameter file's path, or the name of a shipped preset (``paper`` -> scenarios/params/paper.toml)."""
    return resolve_shipped(name, preset_dir(), "parameter", "preset", hidden=("ablation",))


def load_params(path: str | Path | None, base: PlannerParams | None = None) -> PlannerParams:
    """Load PlannerParams overrides from a TOML file or a shipped preset name (``None`` gives the defaults)."""
    if path is None:
        return base or PlannerParams()
    path = resolve_params_path(path)
    data = read_toml(path, "parameter")
    return params_from_mapping(data, str(path), base)


def paper_params() -> PlannerParams:
    """The paper's literal readings (the ``paper`` preset)."""
    return load_params("paper")


def ablation_rows(path: str | Path | None = None) -> list[tuple[str, str, PlannerParams]]:
    """The ablation's rows (name, description, PlannerParams), each the paper preset plus the overrides of
    its row and of every row above it (``scenarios/params/ablation.toml``)."""
    path = Path(path) if path is not None else preset_dir() / "ablation.toml"
    data = read_toml(path, "ablation")
    rows = data.get("row")
    if not isinstance(rows, list) or not rows:
        raise ValueError(f"{path}: expected [[row]] tables")
    out, params = [], paper_params()
    for i, row in enumerate(rows):
        row = dict(row)
        name, desc = row.pop("name", f"row {i}"), row.pop("description", "")
        params = params_from_mapping(row, f"{path}: row {i} ({name})", params)
        out.append((str(name), str(desc), params))
    return out


def validate_planner_params(p: PlannerParams, source: str = "<params>") -> None:
    """Cross-field checks (host side)."""
    if float(p.dt_exec) <= 0 or float(p.dt_plan) <= 0:
        raise ValueError(f"{source}: dt_plan and dt_exec must be positive")


def params_to_toml(p: PlannerParams) -> str:
    """Serialise PlannerParams as a ``[planner]`` TOML table (readable by :func:`load_params`)."""
    lines = ["[planner]"]
    for f in dataclasses.fields(p):
        v = getattr(p, f.name)
        if f.metadata.get("static"):
            lines.append(f"{f.name} = {int(v)}")
        else:
            lines.append(f"{f.name} = {float(v)!r}")
    return "\n".join(lines) + "\n"
