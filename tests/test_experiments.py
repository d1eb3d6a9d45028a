"""The Table 2 bookkeeping of `experiments/language_conditioned.py`: which tasks it runs for a generator, and the
comparison of its rows with the demo-conditioned ones (pure Python; the runs themselves are `gfrl_jax.run.train`,
tested in test_pipeline.py); and `experiments/upright_grasp.py` on two saved rollouts, against RESULTS.md."""

import importlib.util
import json
import os
import sys
import tarfile

import numpy as np
import pytest

_EXP = os.path.join(os.path.dirname(__file__), os.pardir, "experiments")


def _load(name):
    sys.path.insert(0, os.path.abspath(_EXP))  # the script imports its sibling demo_conditioned.py
    try:
        spec = importlib.util.spec_from_file_location(name, os.path.join(_EXP, f"{name}.py"))
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod  # dataclasses look their module up there
        spec.loader.exec_module(mod)
        return mod
    finally:
        sys.path.pop(0)


lc = _load("language_conditioned")
_load("demo_conditioned")  # which lc imports by name inside its functions: in sys.modules for any test order


def _row(task, prior, success, run="genflowrl"):
    return {"task": task, "run": run, "prior": prior, "eval_success": success}


def test_pick_tasks_follows_the_generator_and_names_valid_choices(tmp_path):
    with open(tmp_path / "config.json", "w") as f:
        json.dump({"data": {"tasks": ["opening", "pick_place", "door_close"]}}, f)
    trained = lc.generator_tasks(str(tmp_path))
    assert trained == ("opening", "pick_place", "door_close")
    assert lc.pick_tasks((), trained) == ("pick_place", "opening")  # suite order, MetaWorld task left out
    assert lc.pick_tasks(("opening",), trained) == ("opening",)
    with pytest.raises(ValueError, match="its tasks: opening, pick_place, door_close"):
        lc.pick_tasks(("pouring",), trained)
    with pytest.raises(ValueError, match="valid: pick_place, pouring, opening, folding, pivoting"):
        lc.pick_tasks(("door_close",), trained)
    with pytest.raises(ValueError, match="--tasks"):
        lc.pick_tasks((), None)
    with pytest.raises(FileNotFoundError, match="no config.json"):
        lc.generator_tasks(str(tmp_path / "missing"))


def test_unseen_scenes_names_the_tasks_whose_overrides_the_generator_never_saw(tmp_path):
    src = [{"task": "folding", "embodiment": "arm", "env_overrides": {"grid": 5, "subgoal": "grasp"}},
           {"task": "pick_place", "embodiment": "arm", "env_overrides": {}},
           {"task": "pick_place", "embodiment": "floating", "env_overrides": {}}]
    with open(tmp_path / "config.json", "w") as f:
        json.dump({"data": {"tasks": ["folding", "pick_place"], "source_env": src}}, f)
    g = str(tmp_path)
    assert lc.unseen_scenes(g, ("folding",), ("grid=5", "subgoal=grasp", "flow_gate=lift")) == []  # reward-only
    # the subgoal test's settings move a dataset's subgoal frames, not the scenes: seen either way
    assert lc.unseen_scenes(g, ("folding",), ("grid=5",)) == []
    assert lc.unseen_scenes(g, ("pick_place",), ("subgoal=grasp", "grasp_max_tilt_deg=30")) == []
    (line,) = lc.unseen_scenes(g, ("folding",), ("grid=5", "subgoal=grasp", "table_contact=limit"))
    assert line.startswith("folding: this run's env overrides {'grid': 5, 'table_contact': 'limit'} match none")
    assert "({'grid': 5})" in line
    (line,) = lc.unseen_scenes(g, ("folding", "pick_place"), ())
    assert line.startswith("folding:") and "{'grid': 5}" in line
    with open(tmp_path / "config.json", "w") as f:  # a run trained before the sources' envs were recorded
        json.dump({"data": {"tasks": ["folding"]}}, f)
    assert lc.unseen_scenes(g, ("folding",), ()) == []


def test_compare_gaps_and_the_five_point_line():
    lang = [_row("pick_place", "generator", [0.90, 0.96, 0.93]),
            _row("pick_place", "generator, paraphrases", [0.80, 0.70, 0.90]),
            _row("pouring", "generator", [0.50, 0.60, 0.70]),
            _row("folding", "generator", [0.40, 0.40, 0.40])]
    demo = [{"task": "pick_place", "run": "genflowrl", "embodiment": "arm", "eval_success": [1.0, 0.97, 0.95]},
            _row("pick_place", "demos (arm)", [0.0, 0.0, 0.0], run="psr"),  # the baseline, not compared
            _row("pouring", "demos (floating)", [1.0, 1.0, 1.0]),  # another body's demos, not compared
            _row("pouring", "demos (arm)", [0.9, 0.9, 0.9]),
            _row("folding", "demos (arm)", [0.9, 0.9, 0.9])]
    rows = {r["task"]: r for r in lc.compare(lang, demo, ("pick_place", "pouring", "opening", "folding"))}
    pp = rows["pick_place"]
    assert pp["generated"] == pytest.approx(93.0) and pp["paraphrased"] == pytest.approx(80.0)
    assert pp["demo"] == pytest.approx(97.333333) and pp["gap"] == pytest.approx(-4.333333)
    assert pp["within_5"] is True and (pp["paper_demo"], pp["paper_language"]) == (100.0, 95.0)
    assert rows["pouring"]["gap"] == pytest.approx(-30.0) and rows["pouring"]["within_5"] is False
    assert rows["opening"]["generated"] is None and rows["opening"]["within_5"] is None  # not run
    assert rows["folding"]["gap"] == pytest.approx(-50.0) and rows["folding"]["within_5"] is None  # no target
    text = lc.table(list(rows.values()))
    assert "| pick_place | 100 | 95 | 97.3 | 93.0 | 80.0 | – | -4.3 | yes |" in text
    assert "| opening | 100 | 95 | – | – | – | – | – | – |" in text
    rows = lc.compare(lang + [_row("pick_place", lc.EVAL_PARAPHRASE, [0.5, 0.6, 0.7])], demo, ("pick_place",))
    assert rows[0]["paraphrased_eval"] == pytest.approx(60.0) and rows[0]["paraphrased"] == pytest.approx(80.0)


def test_rotation_scale_is_r2_sin_theta_for_a_rigid_turn():
    """`experiments/rotation_scale.py`: points at radius R about their centroid, turned by θ, give |δ_rot| = R² sin θ
    (eq. 2 through `gfrl_jax.delta_flow`), whatever the hidden points."""
    import numpy as np

    rs = _load("rotation_scale")
    ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    uv = np.stack([200 + 10 * np.cos(ang), 150 + 10 * np.sin(ang)], -1)[None]  # [1, 16, 2], R = 10 px
    visible = np.ones((1, 16), bool)
    np.testing.assert_allclose(rs.turned_rotation(uv, visible, 30.0), [50.0], rtol=1e-4)
    # a hidden point does not count: move it far off and hide it (the rest are symmetric pairs, R still 10)
    uv2 = uv.copy()
    uv2[0, 0] = (900.0, -400.0)
    visible[0, 0] = visible[0, 8] = False
    np.testing.assert_allclose(rs.turned_rotation(uv2, visible, 30.0), [50.0], rtol=1e-4)


def test_grasp_yaw_offset_turns_the_fingers_before_the_close():
    """`envs.experts.pick_place.mug_grasp_yaw(offset=...)` (`flow_tempo.py --grasp-yaws`): before the close phase
    the yaw goal is the mug's face nearest the tool, turned by the offset; from the close on the current yaw."""
    import jax.numpy as jnp
    import numpy as np

    from envs.experts.common import down_rot
    from envs.experts.pick_place import GRASP_PHASES, mug_grasp_yaw

    tool = down_rot(jnp.float32(0.1))
    c, s = np.cos(0.3), np.sin(0.3)
    mug = jnp.asarray([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # mug yaw 0.3 rad
    before = jnp.int32(GRASP_PHASES[2] - 1)
    assert float(mug_grasp_yaw(before, tool, mug)) == pytest.approx(0.3, abs=1e-5)
    assert float(mug_grasp_yaw(before, tool, mug, np.deg2rad(20.0))) == pytest.approx(0.3 + np.deg2rad(20), abs=1e-5)
    # a face π away is the same face: the goal stays within π/2 of the tool's yaw
    assert float(mug_grasp_yaw(before, tool, mug, np.pi)) == pytest.approx(0.3, abs=1e-5)
    assert float(mug_grasp_yaw(jnp.int32(GRASP_PHASES[2]), tool, mug, 0.5)) == pytest.approx(0.1, abs=1e-5)


@pytest.mark.parametrize("kw, match", [
    ({"task": "pouring", "grasp_yaws": (10.0,)}, "for --task pick_place only"),
    ({"task": "pick_place", "pour_tilts": (40.0,)}, "for --task pouring only"),
    ({"task": "pick_place", "grasp_yaws": (60.0,)}, r"\[-45, 45\] degrees"),
    ({"task": "pouring", "pour_tilts": (120.0,)}, r"\[0, 90\] degrees"),
    ({"task": "pick_place", "rot_weight": -1.0}, "--rot-weight must be >= 0"),
    ({"task": "opening", "carry_heights": (0.1,)}, "for --task pick_place or pouring"),
    ({"task": "pouring", "carry_heights": (0.03,)}, r"\[0.045, 0.3\] m"),
    ({"task": "pouring", "env_overrides": ("subgoal=pinch",)}, "subgoal must be"),
    ({"task": "sweeping"}, "--task must be one of pick_place, .*stick_pull"),
    ({"task": "assembly", "speeds": (2.0,)}, "no phase clock"),
    ({"task": "pick_place", "stall_after": (5,)}, "for the MetaWorld suite"),
    ({"task": "assembly", "stall_after": (-2,)}, r">= 0 steps, or -1"),
    ({"task": "stick_pull", "peg_offsets": (2.0,)}, "for --task assembly only"),
    ({"task": "assembly", "peg_offsets": (12.0,)}, r"\[-10, 10\] cm"),
    ({"task": "lever_pull", "ring_hovers": (2.0,)}, "for --task assembly only"),
    ({"task": "assembly", "ring_hovers": (-1.0,)}, r"\[0, 20\] cm"),
    ({"task": "pouring", "carry_speeds": (0.5,)}, "--carry-speeds is for the MetaWorld suite"),
    ({"task": "assembly", "carry_speeds": (0.0,)}, r"must be in \(0, 1\]"),
])
def test_flow_tempo_refuses_bad_knobs(kw, match):
    """`experiments/flow_tempo.py` stops at once on an expert knob its task has not, or a value out of range."""
    ft = _load("flow_tempo")
    with pytest.raises(ValueError, match=match):
        ft.main(ft.Args(**kw))


def test_folding_solver_settings_parse_and_refuse_bad_input():
    """`experiments/folding_solver.py` reads ``SOLVER[:ITER[:LS]]`` and names the valid form on anything else,
    before the first (slow) compile."""
    fs = _load("folding_solver")
    assert fs.parse_setting("newton") == {"solver": "newton", "iterations": 5, "ls_iterations": 8}
    assert fs.parse_setting("cg:20") == {"solver": "cg", "iterations": 20, "ls_iterations": 8}
    assert fs.parse_setting("cg:20:4") == {"solver": "cg", "iterations": 20, "ls_iterations": 4}
    for bad, match in [("pgs:5", "one of newton, cg"), ("cg:0", "iterations '0' is not a positive integer"),
                       ("cg:20:x", "ls_iterations 'x'"), ("cg:1:2:3", "expected SOLVER")]:
        with pytest.raises(ValueError, match=match):
            fs.parse_setting(bad)
    with pytest.raises(ValueError, match="one of newton, cg"):
        fs.main(fs.Args(settings=("newton", "bogus")))


def test_physics_step_scenes_parse_and_refuse_bad_input():
    """`experiments/physics_step.py` names the valid tasks and grids before it builds anything."""
    ps = _load("physics_step")
    assert ps.parse_scene("pick_place") == ("pick_place", {})
    assert ps.parse_scene("folding:9") == ("folding", {"grid": 9})
    for bad, match in [("fold", "valid: pick_place"), ("pick_place:7", "for folding only"),
                       ("folding:6", "GRID one of 5, 7, 9")]:
        with pytest.raises(ValueError, match=match):
            ps.parse_scene(bad)


def test_compile_flags_sets_parse_and_refuse_bad_input():
    """`experiments/compile_flags.py` turns ``a=1,b`` into XLA_FLAGS and refuses what is not an xla_ flag."""
    cf = _load("compile_flags")
    assert cf.xla_flags("none") == ""
    assert cf.xla_flags("xla_backend_optimization_level=0,xla_llvm_disable_expensive_passes=true") == (
        "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true")
    with pytest.raises(ValueError, match="no leading --"):
        cf.xla_flags("--xla_backend_optimization_level=0")
    with pytest.raises(ValueError, match="valid: pick_place"):
        cf.main(cf.Args(tasks=("fold",)))


def test_demo_conditioned_refuses_bad_input_before_training():
    dc = _load("demo_conditioned")
    with pytest.raises(ValueError, match="rot-weight must be >= 0"):
        dc.main(dc.Args(rot_weight=-1.0))
    with pytest.raises(ValueError, match="valid tasks"):
        dc.main(dc.Args(tasks=("pick_n_place",)))
    with pytest.raises(ValueError, match="valid: genflowrl, psr, rnd"):
        dc.main(dc.Args(baselines=("sparse",)))
    # a bad env override or run setting of any task stops before the first task's run
    with pytest.raises(ValueError, match="subgoal must be"):
        dc.main(dc.Args(tasks=("opening", "pouring"), env_overrides=("subgoal=pinch",)))
    with pytest.raises(ValueError, match="unknown override"):
        dc.main(dc.Args(tasks=("pouring",), env_overrides=("subgoals=grasp",)))
    with pytest.raises(ValueError, match="num_envs"):
        dc.main(dc.Args(tasks=("pouring", "opening"), num_envs=-4, together=True))
    with pytest.raises(ValueError, match="flow-scale must be > 0"):
        dc.main(dc.Args(flow_scale=0.0))
    with pytest.raises(ValueError, match=r"--subgoal-share must be in \[0, 1\]"):
        dc.main(dc.Args(subgoal_share=1.5, together=True))
    with pytest.raises(ValueError, match=r"--gate-floor must be in \[0, 1\]"):
        dc.main(dc.Args(gate_floor=-0.1))
    with pytest.raises(ValueError, match="updates_per_step"):
        dc.main(dc.Args(tasks=("folding",), updates_per_step=-2))
    with pytest.raises(ValueError, match="--sweep and --together"):
        dc.main(dc.Args(sweep="rot_weight=0.001,0.02", together=True))
    with pytest.raises(ValueError, match="may not name beta or rnd_coef"):
        dc.main(dc.Args(sweep="beta=0,0.75"))
    with pytest.raises(ValueError, match="NAME one of"):
        dc.main(dc.Args(sweep="rot_wieght=0.001"))


def test_demo_conditioned_resume_needs_every_runs_checkpoint(tmp_path):
    """`--resume` checks every run's folder before the first run starts, and names the way to start one."""
    dc = _load("demo_conditioned")
    os.makedirs(tmp_path / "pivoting_arm_genflowrl+psr" / "checkpoints")
    args = dict(out_dir=str(tmp_path), resume=True)
    with pytest.raises(FileNotFoundError, match=r"opening_arm_genflowrl\+psr holds no checkpoint.*without --resume"):
        dc.main(dc.Args(tasks=("pivoting", "opening"), together=True, **args))
    with pytest.raises(FileNotFoundError, match=r"pivoting_arm_genflowrl holds no checkpoint"):
        dc.main(dc.Args(tasks=("pivoting",), **args))


def test_demo_conditioned_env_overrides_get_a_dataset_of_their_own():
    dc = _load("demo_conditioned")
    assert dc.demos_path("pouring", "arm", ()) == ""  # the run's default dataset
    path = dc.demos_path("pouring", "floating", ("subgoal=grasp", 'scene={"iterations": 3}'))
    assert path == os.path.join("data", "pouring_floating_subgoal-grasp_scene---iterations---3-.npz")
    # reward-only overrides name no dataset of their own: the demos are the same
    assert dc.demos_path("pouring", "arm", ("subgoal=grasp", "flow_gate=lift", "rot_weight=0.02")) == \
        os.path.join("data", "pouring_arm_subgoal-grasp.npz")
    assert dc.demos_path("pouring", "arm", ("flow_gate=lift",)) == ""


def test_demo_conditioned_runs_take_the_tasks_reward_choices(tmp_path, monkeypatch):
    """Each task's run is its preset for that task (`config.TASK_CHOICES`: CoffeePush's C = 625, Assembly's
    observation), every baseline of it, and a flag given wins."""
    import gfrl_jax.run

    dc = _load("demo_conditioned")
    seen = []

    class Stop(Exception):
        pass

    def fake_train(cfg):
        seen.append(cfg)
        raise Stop

    monkeypatch.setattr(gfrl_jax.run, "train", fake_train)
    for args, want in ((dict(tasks=("coffee_push",), together=True), 625.0), (dict(tasks=("door_close",)), 10_000.0),
                       (dict(tasks=("coffee_push",), flow_scale=2500.0), 2500.0)):
        with pytest.raises(Stop):
            dc.main(dc.Args(out_dir=str(tmp_path), **args))
        assert (seen[-1].task, seen[-1].flow_scale, seen[-1].rot_weight) == (args["tasks"][0], want, 1.0)
    # the task's env overrides (Assembly's observation), an item given winning over its field's
    for given, want in (((), ("convention=project_state",)), (("convention=project", "success_any=false"),
                                                               ("convention=project", "success_any=false"))):
        with pytest.raises(Stop):
            dc.main(dc.Args(out_dir=str(tmp_path), tasks=("assembly",), together=True, env_overrides=given))
        assert (seen[-1].env_overrides, seen[-1].flow_scale) == (want, 625.0)


def test_demo_conditioned_together_rolls_out_every_baseline_with_one_restore(tmp_path, monkeypatch):
    """`--together --rollout`: the rows (results.json) are written before the rollouts, which a call's time limit
    may cut, and each baseline's best member is rolled out by one `rollout_runs` call for the run folder (one
    restore, one compile), saved as rollout_<baseline>.npz."""
    import gfrl_jax.render
    import gfrl_jax.run

    dc = _load("demo_conditioned")
    run_dir = str(tmp_path / "run")
    members = [{"beta": b, "rnd_coef": 0.0, "value": b, "seed": i % 2} for i, b in enumerate((0.75, 0.75, 0.0, 0.0))]
    summary = {"members": members, "eval_success": [0.1, 0.4, 0.0, 0.2], "eval_success_any": [0.2, 0.5, 0.0, 0.3],
               "eval_subgoal_any": [1.0, 1.0, 0.0, 0.5], "run_dir": run_dir, "device": "cpu", "eval_episodes": 8,
               "env_steps_per_member": 1000, "wall_s": 5.0, "time_to": {}}
    calls = []

    def fake_rollout_runs(path, order, tries=1, **_):
        with open(tmp_path / "out" / "results.json") as f:
            calls.append((path, list(order), tries, [r["run"] for r in json.load(f)]))
        return [{"task": "pivoting", "env_overrides": {}, "poses": {"qpos": np.zeros((3, 2))},
                 "keypoints": np.full((3, 4, 3), i, np.float32), "prior": None, "success": i == 1, "demo_index": 0,
                 "member": i, "expert": False, "tries": tries, "try_index": 0, "success_rate": 0.5, "metrics": {}}
                for i in order]

    monkeypatch.setattr(gfrl_jax.run, "train", lambda cfg: summary)
    monkeypatch.setattr(gfrl_jax.render, "rollout_runs", fake_rollout_runs)
    monkeypatch.setattr(dc, "baseline_time_to", lambda *_: {})
    monkeypatch.setattr(dc, "baseline_curves", lambda *_, **__: "curves.png")
    rows = dc.main(dc.Args(tasks=("pivoting",), baselines=("genflowrl", "psr"), together=True, rollout=True,
                           out_dir=str(tmp_path / "out")))
    assert [r["run"] for r in rows] == ["genflowrl", "psr"]
    assert calls == [(run_dir, [1, 3], dc.ROLLOUT_TRIES, ["genflowrl", "psr"])]  # each baseline's best, one call
    from gfrl_jax.render import load_rollout

    for name, member in (("genflowrl", 1), ("psr", 3)):
        back = load_rollout(os.path.join(run_dir, f"rollout_{name}.npz"))
        assert back["member"] == member and back["success"] == (member == 1)
        assert (back["keypoints"] == member).all()


def test_benchmark_builds_its_few_demos_beside_the_default_dataset(tmp_path, monkeypatch):
    """The benchmark's small dataset must not become a later run's default one (an Assembly run once trained on
    the benchmark's 128 demos): it uses the default dataset where one exists, else one of its own."""
    bench = _load("benchmark")
    monkeypatch.chdir(tmp_path)
    assert bench.bench_demos_path("stick_pull", "arm", 128) == os.path.join("data", "stick_pull_arm_bench128.npz")
    os.makedirs("data")
    open(os.path.join("data", "stick_pull_arm.npz"), "w").close()
    assert bench.bench_demos_path("stick_pull", "arm", 128) == os.path.join("data", "stick_pull_arm.npz")


def test_subgoal_events_refuses_bad_input():
    se = _load("subgoal_events")
    with pytest.raises(ValueError, match="valid tasks"):
        se.main(se.Args(task="pour"))
    with pytest.raises(ValueError, match=r"noise-corr must be in \[0, 1\)"):
        se.main(se.Args(noise_corr=1.0))
    with pytest.raises(ValueError, match="std must be > 0"):
        se.main(se.Args(std=0.0))
    with pytest.raises(ValueError, match="policy must be noise or hover"):
        se.main(se.Args(policy="expert"))


@pytest.mark.parametrize("kw, match", [
    ({"task": "opening"}, "mug task, pouring or pick_place"),
    ({"stds": ()}, "stds must be one or more numbers >= 0"),
    ({"stds": (0.5, -0.1)}, "stds must be one or more numbers >= 0"),
    ({"noise_corr": 1.0}, r"noise-corr must be in \[0, 1\)"),
    ({"scales": (0.0,)}, "scales must be one or more numbers > 0"),
    ({"episodes": 0}, "episodes must be >= 1"),
    ({"env_overrides": ("no_such_field=1",)}, "unknown"),
])
def test_lift_from_grasp_refuses_bad_input(kw, match):
    lg = _load("lift_from_grasp")
    with pytest.raises(ValueError, match=match):
        lg.main(lg.Args(**kw))  # before any env or dataset is built


def test_lift_from_grasp_demo_pace_reads_the_carry_after_each_grasp(tmp_path):
    """`demo_pace`: the mean keypoint's displacement from the first frame, k steps after each demo's own
    `subgoal_t`, averaged over demos; non-finite points are left out; past the end it reads the last frame."""
    lg = _load("lift_from_grasp")
    flow = np.zeros((2, 10, 3, 3), np.float32)
    for i, t0 in enumerate((2, 4)):  # demo i moves 5 px a step along x from its grasp frame t0 on
        flow[i, t0:, :, 0] = 5.0 * np.arange(1, 11 - t0)[:, None]
    flow[0, :, 2, :2] = np.inf  # an invisible point, everywhere
    np.savez(tmp_path / "d.npz", flow=flow, subgoal_t=np.array([1, 3]))
    pace = lg.demo_pace(str(tmp_path / "d.npz"), offsets=(0, 1, 3, 20))
    assert pace == pytest.approx({0: 0.0, 1: 5.0, 3: 15.0, 20: 0.5 * (40.0 + 30.0)})


def test_rollout_pose_refuses_bad_input(tmp_path):
    rp = _load("rollout_pose")
    with pytest.raises(FileNotFoundError, match="no rollout file"):
        rp.main(rp.Args(rollout=str(tmp_path / "missing.npz")))


def test_rollout_pose_reads_a_saved_rollout():
    """On a rollout the H100 returned (results/): the first step is the home pose (tool down, fingers open)."""
    rp = _load("rollout_pose")
    path = os.path.join(os.path.dirname(_EXP), "results",
                        "h100_2026-12-22_pouring_c10000_subgoal_explore05_corr09_rotw0001", "rollout_genflowrl.npz")
    rows = rp.main(rp.Args(rollout=path, steps=(0, 20, 1000)))
    assert [r["step"] for r in rows] == [0, 20, 100]  # clipped to the 100-step rollout
    np.testing.assert_allclose(rows[0]["tool_axis"], [0.0, 0.0, -1.0], atol=0.01)
    np.testing.assert_allclose(rows[0]["fingers_cm"], [6.0, 6.0], atol=0.05)
    assert rows[0]["object_lift_cm"] == 0.0 and rows[0]["object_tilt_deg"] < 1.0  # the mug stands on the table
    assert all(0.0 <= r["object_tilt_deg"] <= 180.0 for r in rows)


def test_rollout_metrics_compares_the_object_with_the_prior(tmp_path):
    """Per step: the visible keypoints' centroid against the prior's at the recorded `flow/frame` and at its last
    frame, beside the recorded metrics (checked on a hand-made rollout); an old file without metrics compares
    with the prior's frame of the same index."""
    from gfrl_jax.render import load_rollout, save_rollout

    rm = _load("rollout_metrics")
    T, N = 4, 3
    rng = np.random.default_rng(0)
    kp = np.concatenate([rng.uniform(0, 480, (T + 1, N, 2)), np.ones((T + 1, N, 1))], axis=-1)
    kp[2, 0, 2] = 0.0  # one hidden keypoint at step 2: left out of its centroid
    prior = np.concatenate([rng.uniform(0, 480, (T + 1, N, 2)), np.ones((T + 1, N, 1))], axis=-1)
    frame = np.array([0, 0, 1, 3, 4], np.float32)
    metrics = {"flow/frame": frame, "subgoal": np.array([0, 0, 1, 1, 1], np.float32),
               "d_grip": np.full(T + 1, 0.0123, np.float32), "reward/total": np.linspace(0, 1, T + 1, dtype=np.float32)}
    r = {"task": "pick_place", "env_overrides": {}, "success": False, "demo_index": 0, "member": 0, "expert": False,
         "poses": {"qpos": np.zeros((T + 1, 2))}, "keypoints": kp, "prior": prior, "metrics": metrics}
    back = load_rollout(save_rollout(str(tmp_path / "r.npz"), r))
    assert sorted(back["metrics"]) == sorted(metrics)
    rows = rm.step_rows(back, (0, 2, 99))
    assert [row["step"] for row in rows] == [0, 2, 4]
    assert [row["visible"] for row in rows] == [N, N - 1, N]  # visible now and in the first frame
    for row in rows:
        t = row["step"]
        vis = kp[t, :, 2] > 0.5
        c = kp[t, vis, :2].mean(0)
        f = int(frame[t])
        assert row["prior_frame"] == f
        assert row["to_prior_px"] == pytest.approx(np.linalg.norm(c - prior[f, :, :2].mean(0)), abs=0.051)
        assert row["to_prior_end_px"] == pytest.approx(np.linalg.norm(c - prior[-1, :, :2].mean(0)), abs=0.051)
        assert row["d_grip"] == pytest.approx(1.2) and row["subgoal"] == metrics["subgoal"][t]
        assert "reward/flow" not in row  # not recorded in this file
    old = rm.step_rows({**back, "metrics": {}}, (2,))[0]
    assert old["prior_frame"] == 2 and "subgoal" not in old
    with pytest.raises(ValueError, match="non-negative steps"):
        rm.step_rows(back, (-1,))


def test_rollout_metrics_reads_named_joints_from_the_saved_qpos():
    """`--joints`: a free joint's xyz, a slide's value, by name from the scene's joint table; an unknown name stops
    with the joints there are."""
    import mujoco

    rm = _load("rollout_metrics")
    model = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body name="a"><joint name="s" type="slide"/><geom size="0.1"/></body>'
        '<body name="b"><freejoint name="f"/><geom size="0.1"/></body></worldbody></mujoco>')
    slices = rm.joint_slices(model, ("f", "s"))
    assert slices == {"f": slice(1, 4), "s": slice(0, 1)}
    qpos = np.arange(3 * model.nq, dtype=np.float64).reshape(3, model.nq) / 1000.0
    rows = rm.joint_rows(qpos, slices, [0, 2])
    assert rows[1] == {"f": qpos[2, 1:4].round(3).tolist(), "s": [qpos[2, 0]]}
    with pytest.raises(ValueError, match="its joints: s, f"):
        rm.joint_slices(model, ("hand",))


def test_replay_reward_settings_and_episode_summary():
    """A setting's words go over the rollout's own overrides; an episode's summary sums eq. 5 over its steps and
    averages R_δ over the steps the flow term acts (subgoal held, no success)."""
    rr = _load("replay_reward")
    assert rr.settings_overrides({"tracked": "stick", "beta": 0.5}, "tracked=stick_thermos flow_objects=each") == {
        "tracked": "stick_thermos", "beta": 0.5, "flow_objects": "each"}
    assert rr.settings_overrides({"tracked": "stick"}, "") == {"tracked": "stick"}
    metrics = {"subgoal": np.array([0, 1, 1, 1, 1.0]), "success": np.array([0, 0, 0, 1, 1.0]),
               "reward/delta": np.array([1.0, 0.2, 0.6, 0.9, 0.9])}
    row = rr.episode_row(np.array([0.1, 0.4, 0.7, 1.0, 1.0]), metrics)
    assert row == {"return": 3.2, "r_delta_carry": 0.4, "subgoal_steps": 4, "success_steps": 2}
    assert rr.episode_row(np.zeros(2), {k: np.zeros(2) for k in metrics})["r_delta_carry"] is None


def test_replay_reward_final_joints():
    """`--joints` reads each joint's slice of the last recorded qpos row, rounded to mm."""
    rr = _load("replay_reward")
    qpos = np.array([[0.0, 1.0, 2.0, 3.0], [0.12341, 0.5, 0.98765, -0.00049]])
    assert rr.final_joints(qpos, {"nut": slice(0, 3), "slide": slice(3, 4)}) == {
        "nut": [0.123, 0.5, 0.988], "slide": [-0.0]}
    assert rr.final_joints(qpos, {}) == {}


def test_camera_sensitivity_axis_shifts_on_a_pinhole():
    """A NumPy pinhole at the origin looking down −z (f = 400 px): 10 cm across the view at depth 2 m moves a point
    f · 0.1 / 2 = 20 px, and 10 cm along its line of sight moves it 0 px; a bad point names the form expected."""
    cs = _load("camera_sensitivity")

    def project(p):
        return np.array([240.0 + 400.0 * p[0] / -p[2], 240.0 - 400.0 * p[1] / -p[2]]), float(-p[2])

    shifts = cs.axis_shifts(project, np.array([0.0, 0.0, -2.0]), 0.1)
    np.testing.assert_allclose(shifts, [20.0, 20.0, 0.0], atol=1e-9)
    off_axis = cs.axis_shifts(project, np.array([0.4, 0.0, -2.0]), 0.1)
    np.testing.assert_allclose(off_axis[2], 400.0 * 0.4 * (1 / 1.95 - 1 / 2.05), rtol=1e-9)
    np.testing.assert_array_equal(cs.parse_point("0.1,-0.2,0.3"), [0.1, -0.2, 0.3])
    for bad in ("0.1,0.2", "a,b,c"):
        with pytest.raises(ValueError, match="x,y,z"):
            cs.parse_point(bad)


def test_camera_sensitivity_centroid_motion_uses_the_points_seen_in_both_frames():
    """Two points; in frame 1 the second is hidden, so frame 1's translation is the first point's alone (3 px),
    in frame 2 both are seen and moved (5, 0) and (0, 12): the centroid moved (2.5, 6), 6.5 px; a frame with no
    point seen in both is skipped for the last distance."""
    cs = _load("camera_sensitivity")
    kp = np.zeros((1, 4, 2, 3))
    kp[0, :, :, 2] = 1.0
    kp[0, 0, :, :2] = [[10, 10], [50, 50]]
    kp[0, 1, :, :2], kp[0, 1, 1, 2] = [[13, 10], [0, 0]], 0.0
    kp[0, 2, :, :2] = [[15, 10], [50, 62]]
    kp[0, 3, :, 2] = 0.0
    peak, last = cs.centroid_motion(kp)
    np.testing.assert_allclose(peak, [6.5])
    np.testing.assert_allclose(last, [6.5])
    kp[0, 3, 0] = [14, 14, 1.0]  # frame 3 sees point 0 only: (4, 4) from its start
    np.testing.assert_allclose(cs.centroid_motion(kp)[1], [np.hypot(4, 4)])


def test_keypoint_subset_compares_a_subsets_delta_flow_with_the_whole(tmp_path):
    """On a hand-made flow where only the first two of four points move, the subset's δ-flow differs from the
    whole's by eqs. 1–2 computed in NumPy, and R_δ is eq. 4 of that difference."""
    ks = _load("keypoint_subset")
    p0 = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0]])
    p1 = p0 + np.array([[8.0, 0.0], [8.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    flow = np.concatenate([np.stack([p0, p1])[None], np.ones((1, 2, 4, 1))], axis=-1).astype(np.float32)

    def delta(p):  # eqs. 1-2: centroid translation, mean cross product of the offsets (current x first)
        c = p.mean(1)
        a, b = p[1] - c[1], p[0] - c[0]
        return c[1] - c[0], np.mean(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])

    (tr_all, rot_all), (tr_sub, rot_sub) = delta(flow[0, :, :, :2]), delta(flow[0, :, :2, :2])
    row = ks.compare(flow, 2, (100.0,))
    d_tr, d_rot = np.linalg.norm(tr_all - tr_sub), abs(rot_all - rot_sub)
    assert row["translation_px_max"] == pytest.approx(d_tr, abs=1e-4) and d_tr == pytest.approx(4.0)
    assert row["translation_px_mean"] == pytest.approx(d_tr / 2, abs=1e-4)  # frame 0 differs by nothing
    assert row["rotation_px2_mean"] == pytest.approx(d_rot / 2, abs=1e-3)
    want = np.mean([1.0, 1.0 - min((d_tr ** 2 + d_rot ** 2) / 100.0, 1.0)])
    assert row["r_delta"]["100"] == pytest.approx(want, abs=1e-5)
    assert ks.compare(flow, 4, (100.0,))["r_delta"]["100"] == pytest.approx(1.0)  # the whole set: no difference


def test_demo_conditioned_rollout_members_take_each_settings_best():
    """`--rollout` rolls out the best held-out member of each swept setting, the first one on a tie."""
    dc = _load("demo_conditioned")
    s = {"members": [{"value": 0.1}, {"value": 0.1}, {"value": 0.25}, {"value": 0.25}, {}],
         "eval_success": [0.0, 0.52, 0.04, 0.04, 0.0]}
    assert dc.rollout_members(s, [0, 1, 2, 3]) == [1, 2]
    assert dc.rollout_members(s, [0, 2]) == [0, 2]
    assert dc.rollout_members(s, [4]) == [4]
    # every seed at 0 % at the last step: success at some step decides, then the subgoal held (session 43's
    # Pouring λ = 0.3 run rolled out member 0 while member 1 had poured at some step in 7.8 % of its episodes)
    z = {"members": [{}, {}, {}], "eval_success": [0.0, 0.0, 0.0], "eval_success_any": [0.0, 0.078, 0.0],
         "eval_subgoal_any": [1.0, 1.0, 1.0]}
    assert dc.rollout_members(z, [0, 1, 2]) == [1]
    z["eval_success_any"] = [0.0, 0.0, 0.0]
    z["eval_subgoal_any"] = [0.2, 0.1, 0.9]
    assert dc.rollout_members(z, [0, 1, 2]) == [2]


def test_demo_conditioned_baseline_curves_group_members(tmp_path, monkeypatch):
    """`--together`'s one PNG: each baseline's curve is the mean of its own members' metric at each env step (a
    chunk some member did not evaluate is left out), against hand-written metrics.csv rows."""
    dc = _load("demo_conditioned")
    rows = ["chunk,env_steps,member,seed,eval/success"]
    vals = {0: [0.0, 1.0], 1: [1.0, 1.0], 2: [0.0, 0.0], 3: [0.5, 1.0]}  # member -> its value at chunks 1, 2
    for c, steps in ((1, 1000), (2, 2000)):
        rows += [f"{c},{steps},{m},{m % 2},{v[c - 1]}" for m, v in vals.items()]
    rows.append("3,3000,0,0,1.0")  # member 1 not evaluated at chunk 3
    (tmp_path / "metrics.csv").write_text("\n".join(rows) + "\n")
    import gfrl_jax.run as grun

    captured = {}
    real_plot = grun.plot_curves

    def spy(curves, path, **kw):
        captured.update(curves)
        return real_plot(curves, path, **kw)

    monkeypatch.setattr(grun, "plot_curves", spy)
    path = dc.baseline_curves(str(tmp_path), {"GenFlowRL": [0, 1], "PSR": [2, 3]}, title="t")
    assert path == str(tmp_path / "baselines.png") and os.path.getsize(path) > 1000
    assert sorted(captured) == ["GenFlowRL", "PSR"]
    assert sorted(captured["GenFlowRL"]) == [1000, 2000]  # chunk 3 has one member of two
    np.testing.assert_allclose(captured["GenFlowRL"][1000], [0.0, 1.0])
    np.testing.assert_allclose(captured["GenFlowRL"][2000], [1.0, 1.0])
    np.testing.assert_allclose(captured["PSR"][1000], [0.0, 0.5])
    np.testing.assert_allclose(captured["PSR"][2000], [0.0, 1.0])


def test_demo_conditioned_time_to_is_each_baselines_own(tmp_path):
    """A --together run's summary records the time to a success level for all its members; each baseline's row
    takes its own members' (one stuck PSR seed must not hide GenFlowRL's time), against hand-written rows."""
    dc = _load("demo_conditioned")
    rows = ["chunk,env_steps,wall_s,member,seed,eval/success"]
    vals = {0: [0.5, 0.92, 0.97], 1: [0.96, 0.91, 0.99], 2: [0.0, 0.0, 0.0], 3: [0.9, 0.95, 0.99]}
    for c in (1, 2, 3):
        rows += [f"{c},{1000 * c},{10.0 * c},{m},{m},{v[c - 1]}" for m, v in vals.items()]
    rows.append("4,4000,40.0,0,0,")  # an unevaluated chunk counts for nobody
    (tmp_path / "metrics.csv").write_text("\n".join(rows) + "\n")
    assert dc.baseline_time_to(str(tmp_path), [0, 1]) == {"0.9": {"env_steps": 2000, "wall_s": 20.0},
                                                          "0.95": {"env_steps": 3000, "wall_s": 30.0}}
    assert dc.baseline_time_to(str(tmp_path), [2, 3]) == {}
    assert dc.baseline_time_to(str(tmp_path), [3]) == {"0.9": {"env_steps": 1000, "wall_s": 10.0},
                                                       "0.95": {"env_steps": 2000, "wall_s": 20.0}}


def test_generator_gpu_script_refuses_bad_input():
    """experiments/generator_gpu.sh stops before any build or training on a bad argument or dataset entry."""
    import subprocess

    script = os.path.join(_EXP, "generator_gpu.sh")
    r = subprocess.run(["bash", script, "--bogus"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "the only argument is --resume" in r.stderr
    r = subprocess.run(["bash", script], capture_output=True, text=True, timeout=60,
                       env={**os.environ, "DATASETS": "pick_place", "GEN_OUT": "/tmp/gfrl_gen_gpu_test"})
    assert r.returncode == 2 and "task:embodiment" in r.stderr
    r = subprocess.run(["bash", script], capture_output=True, text=True, timeout=60,
                       env={**os.environ, "EVALS": "heldout test", "GEN_OUT": "/tmp/gfrl_gen_gpu_test"})
    assert r.returncode == 2 and "EVALS entries are heldout, paraphrase or train, got 'test'" in r.stderr
    assert not os.path.exists("/tmp/gfrl_gen_gpu_test/demos")  # stopped before anything was built


def test_run_table_names_baselines_and_first_target_times(tmp_path):
    """run_table.py on hand-written metrics.csv rows: a `--together` run's columns are named by baseline, a plain
    sweep's by value, and each member's first wall-clock at the target is the first chunk it reached it."""
    rt = _load("run_table")
    assert rt.baseline_label("beta=0.75;rnd_coef=0") == "GenFlowRL"
    assert rt.baseline_label("beta=0;rnd_coef=0.1") == "RND"
    assert rt.baseline_label("beta=0.5;rnd_coef=0") == "beta=0.5;rnd_coef=0"  # not one of the baselines
    assert rt.baseline_label("0.25") == "0.25"
    rows = ["chunk,env_steps,wall_s,member,seed,sweep_value,eval/success"]
    vals = {0: (0.5, 0.97, 1.0), 1: ("", 0.2, 0.96)}  # member 1 not evaluated at chunk 1
    for c in range(3):
        rows += [f"{c + 1},{(c + 1) * 1000},{10.0 * (c + 1)},{m},{m},{sv},{vals[m][c]}"
                 for m, sv in ((0, "beta=0.75;rnd_coef=0"), (1, "beta=0;rnd_coef=0"))]
    (tmp_path / "metrics.csv").write_text("\n".join(rows) + "\n")
    out = rt.main(rt.Args(run_dir=str(tmp_path), target=0.95)).splitlines()
    assert out[0] == "| chunk | env steps / member | wall (s) | GenFlowRL/0 | PSR/1 |"
    assert out[2] == "| 1 | 0.00M | 10 | 50.0 | - |"
    assert out[-1].endswith("GenFlowRL/0: 20, PSR/1: 30")


def test_compare_runs_splits_a_together_run_by_baseline(tmp_path):
    """compare_runs.py `--split`: a `--together` run's members give one curve per baseline (labelled by it), a run
    made apart keeps its label, and two curves of one name stop with a message."""
    cr = _load("compare_runs")
    alone, together = tmp_path / "alone", tmp_path / "together"
    alone.mkdir()
    together.mkdir()
    head = "chunk,env_steps,wall_s,member,seed,sweep_value,eval/success"
    (alone / "metrics.csv").write_text("\n".join(
        [head] + [f"{c},{c * 1000},1,{m},{m},,{0.5 * m + 0.1 * c}" for c in (1, 2) for m in (0, 1)]) + "\n")
    (together / "metrics.csv").write_text("\n".join(
        [head] + [f"1,1000,1,{m},{m % 2},{sv},{v}" for m, sv, v in
                  ((0, "beta=0;rnd_coef=0", 0.0), (1, "beta=0;rnd_coef=0", 0.2), (2, "beta=0;rnd_coef=0.1", 0.4),
                   (3, "beta=0;rnd_coef=0.1", 0.8))]) + "\n")
    out = cr.main(cr.Args(run_dirs=(str(alone), str(together)), labels=("GenFlowRL", ""), split=True,
                          columns=())).splitlines()
    assert out[0] == "| env steps / seed | GenFlowRL | PSR | RND |"
    assert out[2] == "| 0.00M | 35.0 ± 25.0 | 10.0 ± 10.0 | 60.0 ± 20.0 |"  # GenFlowRL: 0.1 and 0.6 at chunk 1
    assert out[3].endswith("| - | - |")
    unsplit = cr.main(cr.Args(run_dirs=(str(alone), str(together)), labels=("GenFlowRL", ""), columns=()))
    assert unsplit.splitlines()[0] == "| env steps / seed | GenFlowRL | together |"  # an empty label: the folder
    with pytest.raises(SystemExit, match="two curves named"):
        cr.main(cr.Args(run_dirs=(str(together), str(together)), split=True, columns=()))


def test_language_conditioned_passes_the_run_settings_on(tmp_path, monkeypatch):
    """The language-conditioned row runs `demo_conditioned.main` with the generator prior and the reward / env
    settings it was given (so the two rows differ only in the prior), once more with the paraphrases."""
    dc = _load("demo_conditioned")
    (tmp_path / "config.json").write_text(json.dumps({"data": {"tasks": ["pouring"]}}))
    seen = []
    monkeypatch.setattr(dc, "main", lambda args: seen.append(args) or [])
    lc.main(lc.Args(generator_dir=str(tmp_path), out_dir=str(tmp_path / "out"), paraphrase=True, rot_weight=0.3,
                    subgoal_share=0.1, env_overrides=("subgoal=grasp", "flow_gate=lift"), resume=True, rollout=True))
    assert len(seen) == 2 and [a.generator_paraphrase for a in seen] == [False, True]
    for a in seen:
        assert (a.prior, a.generator_dir, a.tasks) == ("generator", str(tmp_path), ("pouring",))
        assert (a.rot_weight, a.subgoal_share, a.gate_floor, a.resume, a.rollout) == (0.3, 0.1, None, True, True)
        assert a.env_overrides == ("subgoal=grasp", "flow_gate=lift")


def test_eval_paraphrase_evaluates_each_generated_run_again(tmp_path, monkeypatch):
    """`--eval-paraphrase`: every generated GenFlowRL row is evaluated again with paraphrased priors, on its own
    members and as many episodes, and becomes a row of its own that the table's last-but-two column reads."""
    import gfrl_jax.evaluate as gev

    dc = _load("demo_conditioned")
    (tmp_path / "config.json").write_text(json.dumps({"data": {"tasks": ["opening"]}}))
    row = {"task": "opening", "run": "genflowrl", "prior": "generator", "run_dir": "/runs/opening",
           "eval_episodes": 64, "members": [{"member": 0}, {"member": 2}], "eval_success": [0.9, 1.0]}
    monkeypatch.setattr(dc, "main", lambda args: [dict(row)])
    calls = []

    def fake_eval(run_dir, episodes, seed=123, paraphrase=False):
        calls.append((run_dir, episodes, paraphrase))
        return {"episodes": episodes, "members": [{"member": m, "eval/success": 0.1 * (m + 1),
                                                   "eval/subgoal_any": 1.0} for m in range(3)]}

    monkeypatch.setattr(gev, "evaluate_run", fake_eval)
    got = lc.main(lc.Args(generator_dir=str(tmp_path), out_dir=str(tmp_path / "out"), eval_paraphrase=True))
    assert calls == [("/runs/opening", 64, True)]
    saved = json.loads((tmp_path / "out" / "results.json").read_text())
    assert [r["prior"] for r in saved] == ["generator", lc.EVAL_PARAPHRASE]
    assert saved[1]["eval_success"] == pytest.approx([0.1, 0.3])  # members 0 and 2 of the run
    assert got[0]["generated"] == pytest.approx(95.0) and got[0]["paraphrased_eval"] == pytest.approx(20.0)
    with pytest.raises(ValueError, match="gfrl eval --run-dir RUN --paraphrase"):
        lc.main(lc.Args(generator_dir=str(tmp_path), lang_results=(str(tmp_path / "out"),), eval_paraphrase=True))


def test_gif_to_mp4_reads_frames_and_rate_and_refuses_non_gifs(tmp_path):
    from gfrl_jax.render import write_gif

    g2m = _load("gif_to_mp4")
    frames = [np.full((32, 32, 3), v, np.uint8) for v in (0, 128, 255)]
    path = str(tmp_path / "roll.gif")
    write_gif(path, frames, fps=20)  # `gfrl render`'s GIF writer: the rate must survive the file
    got, fps = g2m.read_gif(path)
    assert len(got) == 3 and fps == pytest.approx(20.0)
    np.testing.assert_array_equal(got[1], frames[1])
    with pytest.raises(ValueError, match="not GIF files"):
        g2m.main(g2m.Args(paths=(str(tmp_path / "roll.mp4"),)))
    pytest.importorskip("imageio_ffmpeg")  # the conversion itself needs the `video` extra
    out = g2m.convert(path, remove=True)
    assert out.endswith("roll.mp4") and os.path.getsize(out) > 0 and not os.path.exists(path)


def test_import_results_cleans_logs_and_lays_out_calls(tmp_path):
    ir = _load("import_results")
    bar1 = "train pick_place ×3:  10%|█         | 1.0M/10M [00:10<01:30, 99.0kstep/s, succ=0.00]"
    bar2 = "train pick_place ×3:  20%|██        | 2.0M/10M [00:20<01:20, 99.0kstep/s, succ=0.10]"
    log = (f"start\n\r{bar1}\r{bar2}[gfrl] resumed run after chunk 3\n\r{bar1}\r{bar2}\n"
           "| row |\nrc=0\n")
    assert ir.clean_log(log) == f"start\n{bar2}\n[gfrl] resumed run after chunk 3\n{bar2}\n| row |\nrc=0\n"

    def archive(k, run_files):  # one call's res.tgz, laid out as lent_gpu.sh packs /tmp/r
        root = tmp_path / f"call{k}"
        run = root / "lc" / "pick_place_genflowrl"
        run.mkdir(parents=True)
        for name, text in {"cmd.txt": f"cmd {k}", "date.txt": f"date {k}", "smi.txt": "1 %", "log.txt": log,
                           "commit.txt": f"c{k}", "gpu.txt": "H100"}.items():
            (root / name).write_text(text)
        (root / "lc" / "comparison.json").write_text(f"[{k}]")
        for name, text in run_files.items():
            (run / name).write_text(text)
        path = tmp_path / f"res{k}.tgz"
        with tarfile.open(path, "w:gz") as tar:
            tar.add(root, arcname=".")
        return str(path)

    calls = (archive(1, {"summary.json": "{}"}), archive(2, {"summary.json": '{"k": 2}', "metrics.csv": "a"}))
    dest = tmp_path / "results" / "h100_DATE_NAME"
    files = ir.import_calls(calls, str(dest))
    assert files == sorted(["cmd_call1.txt", "cmd_call2.txt", "date_call1.txt", "date_call2.txt", "smi_call1.txt",
                            "smi_call2.txt", "log_call1.txt", "log_call2.txt", "commit.txt", "gpu.txt",
                            "comparison.json", "summary.json", "metrics.csv"])
    assert (dest / "cmd_call2.txt").read_text() == "cmd 2" and (dest / "commit.txt").read_text() == "c2"
    assert (dest / "summary.json").read_text() == '{"k": 2}' and (dest / "comparison.json").read_text() == "[2]"
    assert (dest / "log_call1.txt").read_text() == ir.clean_log(log)
    with pytest.raises(SystemExit, match="not empty"):
        ir.import_calls(calls, str(dest))
    with pytest.raises(SystemExit, match="is not in the last archive"):
        ir.import_calls(calls, str(tmp_path / "other"), run="lc/nope")
    with pytest.raises(SystemExit, match="no archive"):
        ir.import_calls((str(tmp_path / "missing.tgz"),), str(tmp_path / "third"))


def test_upright_grasp_reproduces_the_recorded_table():
    """RESULTS.md issue 3, "The upright grasp test on the saved Pouring rollouts": from the committed rollouts
    (host MuJoCo, no compile), the toppled λ = 0.3 rollout loses all 92 of its paid steps at 30°, with and
    without the episode latch, and the pouring λ = 0.02 seed keeps all 96."""
    ug = _load("upright_grasp")
    root = os.path.join(os.path.dirname(__file__), os.pardir, "results")
    toppled = ug.rollout_rows(os.path.join(root, "h100_2026-12-23_pouring_subgoal-grasp_lift-gate_share01_rotw03_"
                                                 "genflowrl_3seeds", "rollout_genflowrl_m0.npz"), (30.0,))
    poured = ug.rollout_rows(os.path.join(root, "h100_2026-12-23_pouring_subgoal-grasp_lift-gate_share01_rotw002_"
                                                "genflowrl+psr_3seeds", "rollout_genflowrl_m2.npz"), (30.0,))
    assert (toppled["held"], toppled["kept"], toppled["kept_latched"]) == (92, {"30": 0}, {"30": 0})
    assert toppled["max_tilt_held_low_deg"] == 101.4 and not toppled["success"]
    assert (poured["held"], poured["kept"], poured["kept_latched"]) == (96, {"30": 96}, {"30": 96})
    assert poured["success"] and poured["raised_while_held"] and poured["max_tilt_held_low_deg"] == 8.1


def test_load_rows_reads_results_files_and_run_folders(tmp_path):
    """`language_conditioned.py --demo-results / --lang-results`: a results.json (or its folder) as written, and a
    run folder's members grouped into baselines, the prior from its config (a config that predates the recorded
    prior: the arm's demos)."""
    rows = [_row("opening", "demos (arm)", [1.0, 0.9, 0.8])]
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "results.json").write_text(json.dumps(rows))
    assert lc.load_rows(str(tmp_path / "a")) == rows == lc.load_rows(str(tmp_path / "a" / "results.json"))
    run = tmp_path / "together"
    run.mkdir()
    members = [{"member": i, "beta": b, "rnd_coef": r} for i, (b, r) in enumerate([(0.75, 0.0), (0.0, 0.0),
                                                                                   (0.75, 0.0), (0.75, 0.5)])]
    (run / "summary.json").write_text(json.dumps({"task": "pouring", "members": members,
                                                  "eval_success": [0.5, 0.0, 0.25, 0.75]}))
    (run / "config.json").write_text(json.dumps({"config": {"prior": "generator", "generator_paraphrase": True}}))
    got = {r["run"]: r for r in lc.load_rows(str(run))}
    assert got["genflowrl"]["eval_success"] == [0.5, 0.25] and got["psr"]["eval_success"] == [0.0]
    assert got["rnd"]["eval_success"] == [0.75] and {r["prior"] for r in got.values()} == {"generator, paraphrases"}
    (run / "config.json").write_text(json.dumps({"members": members, "demos": "data/pouring_arm.npz"}))
    assert lc.mean_success(lc.load_rows(str(run)), "pouring", "demos (arm)") == pytest.approx(37.5)
    (run / "eval_paraphrase.json").write_text(json.dumps({"members": [{"member": i, "eval/success": 0.1 * i}
                                                                      for i in range(4)]}))
    again = {r["run"]: r for r in lc.load_rows(str(run)) if r["prior"] == lc.EVAL_PARAPHRASE}
    assert set(again) == {"genflowrl", "psr", "rnd"}
    assert again["genflowrl"]["eval_success"] == pytest.approx([0.0, 0.2])  # members 0 and 2
    with pytest.raises(FileNotFoundError, match="summary.json and config.json"):
        lc.load_rows(str(tmp_path / "missing"))
    (tmp_path / "bad.json").write_text(json.dumps({"task": "opening"}))
    with pytest.raises(ValueError, match="a list of rows"):
        lc.load_rows(str(tmp_path / "bad.json"))


def test_language_conditioned_compare_only_trains_nothing(tmp_path, monkeypatch):
    """`--lang-results` tables earlier calls' rows against the demo-conditioned ones without running anything."""
    dc = _load("demo_conditioned")
    monkeypatch.setattr(dc, "main", lambda args: pytest.fail("compare-only must not train"))
    (tmp_path / "config.json").write_text(json.dumps({"data": {"tasks": ["pick_place"]}}))
    (tmp_path / "lang.json").write_text(json.dumps([_row("pick_place", "generator", [0.96, 0.95, 0.99])]))
    (tmp_path / "demo.json").write_text(json.dumps([_row("pick_place", "demos (arm)", [0.95, 0.95, 0.98])]))
    (row,) = lc.main(lc.Args(generator_dir=str(tmp_path), out_dir=str(tmp_path / "out"),
                             lang_results=(str(tmp_path / "lang.json"),), demo_results=(str(tmp_path / "demo.json"),)))
    assert row["gap"] == pytest.approx(0.6666667) and row["within_5"] is True
    assert json.loads((tmp_path / "out" / "comparison.json").read_text())[0]["within_5"] is True
    assert not (tmp_path / "out" / "results.json").exists()


def test_flow_floor_moves_only_continuous_entries_and_routes_overrides():
    """`experiments/flow_floor.py`: the initial-state entries that are whole numbers in every sample (Folding's
    layout, Opening's variant) are not moved; ``TASK:field=value`` overrides reach that task only."""
    ff = _load("flow_floor")
    inits = np.array([[0.31, -0.02, 0.1, 1.0], [0.35, 0.04, -0.2, 0.0], [0.29, 0.01, 0.3, 1.0]], np.float32)
    np.testing.assert_array_equal(ff.discrete_entries(inits), [False, False, False, True])
    over = ("folding:grid=5", "folding:subgoal=grasp", "opening:variant=2", 'scene={"timestep": 0.01}')
    assert ff.task_overrides("folding", over) == {"grid": 5, "subgoal": "grasp", "scene": {"timestep": 0.01}}
    assert ff.task_overrides("opening", over) == {"variant": 2, "scene": {"timestep": 0.01}}
    with pytest.raises(ValueError, match="unknown task 'foldin'; valid: .*folding"):
        ff.main(ff.Args(tasks=("foldin",)))
    with pytest.raises(ValueError, match="--eps > 0"):
        ff.main(ff.Args(eps=0.0))


def test_example_modes_counts_failures_per_scene_and_bins_init(tmp_path, monkeypatch, capsys):
    modes = _load("example_modes")
    header = "row,task,embodiment,mean_travel_px,max_travel_px,ade_px,fde_px,init_0,init_1\n"
    # four scenes, two seeds: scene 0 fails in both, scene 1 in one, scenes 2-3 in none; init_1 a layout (0/1)
    ades = ([90, 50, 10, 20], [80, 10, 12, 30])
    paths = []
    for s, ade in enumerate(ades):
        p = tmp_path / f"s{s}.csv"
        p.write_text(header + "".join(f"{i},folding,arm,1,1,{a},1,{-0.3 + 0.2 * i},{i % 2}\n"
                                      for i, a in enumerate(ade)))
        paths.append(str(p))
    out = tmp_path / "modes.json"
    monkeypatch.setattr(sys, "argv", ["example_modes.py", "--seeds", *paths, "--bins", "2", "--json", str(out)])
    modes.main()
    got = json.loads(out.read_text())
    assert got["failed_in_k_seeds"] == {"0": 2, "1": 1, "2": 1}
    s0 = got["tables"][paths[0]]
    assert s0["failed_share"] == 0.5 and s0["ade_px_rest"] == 15.0 and s0["ade_px_failed"] == 70.0
    # failure rates per scene: 1, 0.5, 0, 0; init_0 split at its median, init_1 one bin per value
    assert [b[3] for b in got["init"]["init_0"]["bins"]] == [0.75, 0.0]
    assert [(b[0], b[3]) for b in got["init"]["init_1"]["bins"]] == [(0.0, 0.5), (1.0, 0.25)]
    assert "scenes failed in k of the 2 seeds" in capsys.readouterr().out
    other = tmp_path / "other.csv"
    other.write_text(header + "0,folding,arm,1,1,5,1,0,0\n")
    monkeypatch.setattr(sys, "argv", ["example_modes.py", "--seeds", paths[0], str(other)])
    with pytest.raises(SystemExit, match="other scenes"):
        modes.main()


def test_unseen_steps_counts_steps_without_a_point_seen_now_and_at_first():
    us = _load("unseen_steps")
    kp = np.ones((4, 3, 3))
    kp[0, 2, 2] = 0  # point 2 hidden in the first frame: never counts
    kp[1, :2, 2] = 0  # step 1: points 0 and 1 hidden, point 2 visible but not in frame 0 -> unseen
    kp[3, 0, 2] = 0  # step 3: point 1 still seen
    assert us.unseen_share(kp) == (0.25, 0)
    assert us.unseen_share(np.ones((4, 3, 3))) == (0.0, 3)


def test_device_wheels_leave_out_the_unused_folders_and_rewrite_record(tmp_path, capsys):
    import base64
    import hashlib
    import zipfile

    dw = _load("device_wheels")
    src, dst = tmp_path / "whl", tmp_path / "slim"
    src.mkdir()
    members = {"mujoco/__init__.py": b"x = 1\n", "mujoco/experimental/studio.so": b"\0" * 1000,
               "mujoco-3.17.0.dist-info/METADATA": b"Name: mujoco\n"}
    with zipfile.ZipFile(src / "mujoco-3.17.0-cp312-cp312-linux.whl", "w") as z:
        for name, data in members.items():
            z.writestr(name, data)
        z.writestr("mujoco-3.17.0.dist-info/RECORD", "".join(f"{n},,\n" for n in members))
    with zipfile.ZipFile(src / "mujoco_mjx-3.17.0-py3-none-any.whl", "w") as z:
        z.writestr("mujoco/mjx/test_data/arm.xml", "<mujoco/>")
        z.writestr("mujoco/mjx/__init__.py", "")
        z.writestr("mujoco_mjx-3.17.0.dist-info/RECORD", "")
    (src / "rich-15.0.0-py3-none-any.whl").write_bytes(b"copied as is")
    dw.main(["--src", str(src), "--dst", str(dst)])
    with zipfile.ZipFile(dst / "mujoco-3.17.0-cp312-cp312-linux.whl") as z:
        assert sorted(z.namelist()) == ["mujoco-3.17.0.dist-info/METADATA", "mujoco-3.17.0.dist-info/RECORD",
                                        "mujoco/__init__.py"]
        record = z.read("mujoco-3.17.0.dist-info/RECORD").decode().splitlines()
    digest = base64.urlsafe_b64encode(hashlib.sha256(b"x = 1\n").digest()).rstrip(b"=").decode()
    assert f"mujoco/__init__.py,sha256={digest},6" in record
    assert not any("experimental" in line for line in record) and record[-1] == "mujoco-3.17.0.dist-info/RECORD,,"
    with zipfile.ZipFile(dst / "mujoco_mjx-3.17.0-py3-none-any.whl") as z:
        assert "mujoco/mjx/test_data/arm.xml" not in z.namelist() and "mujoco/mjx/__init__.py" in z.namelist()
    assert (dst / "rich-15.0.0-py3-none-any.whl").read_bytes() == b"copied as is"
    assert "3 wheels" in capsys.readouterr().out
    (src / "mujoco_mjx-3.17.0-py3-none-any.whl").unlink()
    with pytest.raises(SystemExit, match="mujoco_mjx-"):
        dw.main(["--src", str(src), "--dst", str(dst)])


def test_device_carry_counts_the_tree_the_device_copies(tmp_path):
    import shutil
    import subprocess

    dw = _load("device_wheels")
    assert dw.tree_bytes(str(tmp_path)) is None  # not a checkout
    if shutil.which("git") is None:
        pytest.skip("no git")
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    (tmp_path / ".gitignore").write_text("big/\n")  # 5 bytes
    (tmp_path / "tracked.py").write_text("x" * 10)
    (tmp_path / "untracked.md").write_text("y" * 7)  # copied too: git does not ignore it
    (tmp_path / "big").mkdir()
    (tmp_path / "big" / "weights.npz").write_bytes(b"\0" * 1000)  # ignored: carried only when named
    subprocess.run(["git", "add", "tracked.py"], cwd=tmp_path, check=True)
    assert dw.tree_bytes(str(tmp_path)) == 5 + 10 + 7


def test_flow_timing_shift_and_warp_match_brute_force():
    import itertools

    ft = _load("flow_timing")
    rng = np.random.default_rng(0)
    true = np.concatenate([rng.normal(size=(6, 4, 2)) * 20, rng.random((6, 4, 1)) > 0.3], axis=-1)
    true[3, :, 2] = 0  # a frame with nothing visible weighs nothing
    gen = rng.normal(size=(6, 4, 2)) * 20
    cost, count = ft.frame_costs(gen, true)
    vis = true[3 + 1, :, 2] > 0.5  # true frame 4 is column 3 (frames 1..T)
    assert np.isclose(cost[1, 3], np.linalg.norm(gen[2] - true[4, :, :2], axis=-1)[vis].mean())
    assert count.tolist() == (true[1:, :, 2] > 0.5).sum(1).tolist() and count[2] == 0
    n = len(count)
    brute = min(sum(cost[i, j] * count[j] for j, i in enumerate(m)) / count.sum()
                for m in itertools.product(range(n), repeat=n) if all(np.diff(m) >= 0))
    shifts = {s: sum(cost[min(max(j - s, 0), n - 1), j] * count[j] for j in range(n)) / count.sum()
              for s in range(-2, 3)}
    ade, s = ft.shift_ade(cost, count, 2)
    assert np.isclose(ft.warp_ade(cost, count), brute) and np.isclose(ade, min(shifts.values()))
    assert np.isclose(shifts[s], ade) and brute <= ade <= shifts[0]
    # a smooth path generated 3 frames late: the shift finds the lag, and re-timing removes most of the error
    t = np.linspace(0, 1, 21)[:, None, None]
    path = np.concatenate([np.broadcast_to(300 * t ** 2, (21, 5, 2)), np.ones((21, 5, 1))], axis=-1)
    late = np.concatenate([path[:1, :, :2].repeat(3, 0), path[:-3, :, :2]])
    cost, count = ft.frame_costs(late, path)
    ade0 = float(np.diag(cost) @ count / count.sum())
    ade, s = ft.shift_ade(cost, count, 5)
    assert s == -3 and ade < 0.3 * ade0 and ft.warp_ade(cost, count) <= ade
    # end_offset: a flow that stops 10 % short of a 100 px move along x and 3 px off in y; hidden points ignored
    true = np.zeros((3, 4, 3))
    true[..., 2] = 1
    true[-1, :, 0] = 100.0
    true[-1, 3, 2] = 0
    true[-1, 3, :2] = 1e4  # hidden at the end: not in the centroid
    gen = true[..., :2].copy()
    gen[-1, :3] = [90.0, -3.0]
    # the true end has no spread (all three points at one place): no spread ratio
    assert ft.end_offset(gen, true) == pytest.approx((100.0, -10.0, 3.0, np.nan), nan_ok=True)
    gen[-1, :3] = [[80.0, -3.0], [90.0, -3.0], [100.0, -3.0]]
    true[-1, :3, 0] = [95.0, 100.0, 105.0]  # true spread 5 px RMS-ish, generated twice that
    assert ft.end_offset(gen, true) == pytest.approx((100.0, -10.0, 3.0, 2.0))
    # end_matching: the right end shape with two points swapped has no matched error
    true[-1, :, :2] = [[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [5.0, 5.0]]
    true[-1, :, 2] = [1, 1, 1, 0]
    gen[-1] = [[10.0, 0.0], [0.0, 0.0], [0.0, 10.0], [99.0, 99.0]]
    assert ft.end_matching(gen, true) == pytest.approx((20.0 / 3, 0.0))
    true[-1, :, 2] = 0
    assert ft.end_offset(gen, true) is None


def test_knn_flow_carries_the_nearest_scenes_tracks_point_by_point(tmp_path, capsys):
    kf = _load("knn_flow")
    rng = np.random.default_rng(0)
    # nearest_scenes against brute force on standardised inits; a constant entry is dropped
    tr, q = rng.normal(size=(9, 3)) * [1.0, 100.0, 0.0], rng.normal(size=(4, 3)) * [1.0, 100.0, 0.0]
    sd = tr[:, :2].std(0)  # centring does not move a difference
    d = (((q[:, None, :2] - tr[None, :, :2]) / sd) ** 2).sum(-1)
    assert kf.nearest_scenes(tr, q, 3).tolist() == np.argsort(d, axis=1)[:, :3].tolist()
    # match_points: the same body first, then the nearest point in that body's frame
    body_q, body_n = np.array([0, 1, 1]), np.array([1, 0, 1, 0])
    local_q = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.0, 0, 0]])
    local_n = np.array([[0.0, 0, 0], [0.5, 0, 0], [0.09, 0, 0], [0.01, 0, 0]])
    assert kf.match_points(body_q, local_q, body_n, local_n).tolist() == [3, 2, 0]
    # match_pixels: the nearest initial image position, whatever the body
    assert kf.match_pixels(np.array([[0.0, 0], [10, 10], [9, 0]]), np.array([[10.0, 9], [1, 1], [8, 1]])).tolist() \
        == [1, 0, 2]
    # match_cells: the body whose centre (its points' mean) is nearest, then that body's nearest point; the nearest
    # point of all (index 2, on body 1 whose centre is far) is passed over
    kp0_n, body_cells = np.array([[0.0, 0], [4, 0], [5, 0], [20, 0]]), np.array([0, 0, 1, 1])
    assert kf.match_pixels(np.array([[4.8, 0.0]]), kp0_n).tolist() == [2]
    assert kf.match_cells(np.array([[4.8, 0.0], [13, 0]]), kp0_n, body_cells).tolist() == [1, 3]
    # carried_flow: the query's own start plus the matched point's displacement
    flow_n = rng.normal(size=(5, 4, 3)) * 10
    kp0 = rng.normal(size=(3, 2)) * 100
    got = kf.carried_flow(kp0, flow_n, np.array([3, 2, 0]))
    for i, j in enumerate([3, 2, 0]):
        assert np.allclose(got[:, i], kp0[i] + flow_n[:, j, :2] - flow_n[0, j, :2])
    # a dataset whose flows are a smooth function of the init: a held-out scene equal to a training one is copied
    # exactly (ADE 0), the no-motion predictor is not, and k = 2 averages its two neighbours
    n, t, p = 12, 6, 5
    init = rng.uniform(-1, 1, size=(n, 2)).astype(np.float32)
    init[-1] = init[0]  # the held-out row 11 duplicates training row 0
    kp_local = rng.normal(size=(n, p, 3)).astype(np.float32) * 0.01
    kp0 = rng.uniform(100, 300, size=(n, p, 2))
    steps = np.linspace(0, 1, t + 1)[None, :, None, None]
    uv = kp0[:, None] + steps * 50 * np.concatenate([init[:, None, None, :1], init[:, None, None, 1:]], -1)
    flow = np.concatenate([uv, np.ones((n, t + 1, p, 1))], -1).astype(np.float16)
    split = np.zeros(n, np.int8)
    split[-3:] = 1
    meta = {"format_version": 2, "task": "pick_place", "embodiment": "arm"}
    path = str(tmp_path / "d.npz")
    np.savez(path, init=init, flow=flow, split=split, kp_local=kp_local, kp_body=np.zeros((n, p), np.int16),
             kp_valid=np.ones((n, p), bool), subgoal_t=np.zeros(n, np.int32), meta=np.array(json.dumps(meta)))
    data = {"init": init, "flow": flow, "split": split, "kp_local": kp_local, "kp_body": np.zeros((n, p))}
    pred, rows = kf.predict(data, 1)
    assert rows.tolist() == [9, 10, 11]
    assert np.abs(pred[2] - flow[11, :, :, :2].astype(np.float32)).max() < 0.5  # float16 flows: 0.25 px steps
    pred2, _ = kf.predict(data, 2)
    nn = kf.nearest_scenes(init[:9], init[9:], 2)
    want = np.mean([kf.carried_flow(flow[9, 0, :, :2].astype(np.float32), flow[j].astype(np.float32),
                                    kf.match_points(np.zeros(p), kp_local[9], np.zeros(p), kp_local[j]))
                    for j in nn[0]], axis=0)
    assert np.allclose(pred2[0], want, atol=1e-3)
    pred_px, _ = kf.predict(data, 1, match="pixel")  # the same neighbour scene, its points matched by image position
    match = kf.match_pixels(flow[11, 0, :, :2].astype(np.float32), flow[0, 0, :, :2].astype(np.float32))
    assert np.allclose(pred_px[2], kf.carried_flow(flow[11, 0, :, :2].astype(np.float32), flow[0].astype(np.float32),
                                                   match), atol=1e-3)
    with pytest.raises(ValueError, match="'body', 'pixel'"):
        kf.predict(data, 1, match="nearest")
    # local_linear: tracks exactly linear in the init offset give back their value at the query; a direction the
    # neighbours do not span (a shared discrete entry: dx = 0 in every row) is left out
    dx = np.concatenate([rng.normal(size=(7, 2)), np.zeros((7, 1))], axis=1)
    a0, b = rng.normal(size=(3, 2)) * 100, rng.normal(size=(3, 3, 2))
    tracks = a0[None] + np.einsum("kp,pij->kij", dx, b)
    assert np.allclose(kf.local_linear(tracks, dx), a0)
    # the flows of the dataset above are linear in the init: the local fit of 4 neighbours is exact (float16 aside)
    pred_lin, _ = kf.predict(data, 4, linear=True)
    assert np.abs(pred_lin - flow[9:, :, :, :2].astype(np.float32)).max() < 0.5
    res = kf.main(kf.Args(demos=(path,), k=(1, 2), linear_k=(4,), frames=4, out=str(tmp_path / "k.json")))
    r = res["tasks"]["pick_place (d.npz)"]
    assert r["examples"] == 3 and r["train_examples"] == 9
    assert r["knn1"]["ade_px"] < r["static"]["ade_px"] and r["static"]["ade_px"] > 1.0
    assert r["lin4"]["ade_px"] < 0.3 < r["knn1"]["ade_px"]
    assert r["grid"]["ade_px"] < 0.1  # tracks linear in time: kept at frames 0, 2, 4, 6 and interpolated, exact
    assert r["lin4"]["max_ade_px"] < 0.3 and r["lin4"]["share_above_threshold"] == 0.0
    assert r["static"]["max_ade_px"] >= r["static"]["ade_px"]
    bent = flow[..., :2].astype(np.float32).copy()
    bent[:, 1] += 10.0  # a frame off the straight line: the grid's interpolation misses it by 10 px
    assert np.allclose(kf.on_frame_grid(bent, 4)[:, 1], flow[:, 1, :, :2].astype(np.float32), atol=0.5)
    with pytest.raises(ValueError, match="valid values"):
        kf.main(kf.Args(demos=(path,), frames=5))
    assert "| pick_place | nearest 1 | 3 |" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="≥ 1"):
        kf.main(kf.Args(demos=(path,), k=(0,)))


def test_cloth_blend_moves_a_point_with_its_cells_four_particles():
    """experiments/cloth_blend.py: a keypoint's lattice place from its particle and its world offset under the
    cloth's yaw, and its track the bilinear blend of the cell's corner particles' displacements."""
    import envs.folding as fold

    cb = _load("cloth_blend")
    assert cb.CLOTH_SIDE == fold.CLOTH_SIDE and cb.LAYOUT_DIAGONAL == fold.LAYOUT_DIAGONAL
    assert cb.HANDLE_POINT_Z == fold.HANDLE_POINT_Z
    grid, s = 3, fold.CLOTH_SIDE / 2
    # layout 0, δ = 0: φ = −π/4, the cloth's +x axis is the world's −y; a world offset (0, −s/2) is half a cell along i
    coords = cb.lattice_coords(np.array([4, 0]), np.array([[0.0, -0.5 * s, 0.01], [0.0, 0.0, 0.0]]),
                               np.array([0.55, 0.05, 0.0, 0.0]), grid)
    assert np.allclose(coords, [[1.5, 1.0], [0.0, 0.0]])
    # particles 4 = (1, 1) and 7 = (2, 1) move by 10 and 30 px along u; particle 0 stays; every particle has a point
    t1 = 3
    body = np.arange(grid * grid)
    flow = np.zeros((t1, grid * grid, 3))
    flow[..., 0], flow[..., 2] = 100.0 + body, 1.0
    flow[:, 4, 0] += np.array([0.0, 5.0, 10.0])
    flow[:, 7, 0] += np.array([0.0, 15.0, 30.0])
    pts = np.concatenate([body, [4, 0]])  # the two points above as extra keypoints on particles 4 and 0
    flow_all = np.concatenate([flow, np.stack([flow[:, 4], flow[:, 0]], axis=1)], axis=1)
    all_coords = np.concatenate([np.stack([body // grid, body % grid], -1).astype(float), coords])
    out, ok = cb.blend_tracks(flow_all, pts, all_coords, grid)
    assert ok.all()
    assert np.allclose(out[:, 9, 0], 104.0 + np.array([0.0, 10.0, 20.0]))  # halfway: the mean of 4's and 7's
    assert np.allclose(out[:, :9], flow)  # a point at a particle's centre keeps that particle's track
    assert np.allclose(out[:, 10], flow[:, 0]) and np.allclose(out[..., 2], 1.0)
    # past the lattice's edge (a rim point of particle 7 = (2, 1), half a cell out along i): clamped onto the edge,
    # it moves with particle 7
    assert np.allclose(cb.lattice_coords(np.array([7]), np.array([[0.0, -0.5 * s, 0.0]]),
                                         np.array([0.55, 0.05, 0.0, 0.0]), grid), [[2.0, 1.0]])
    # a handle point (rigid) keeps its own track
    out4, ok4 = cb.blend_tracks(flow_all, pts, all_coords, grid, rigid=np.arange(11) == 9)
    assert not ok4[9] and ok4[:9].all() and np.allclose(out4[:, 9], flow_all[:, 9])
    # a cell with a corner particle that carries no keypoint: the point keeps its own track
    out2, ok2 = cb.blend_tracks(flow_all[:, [4, 9]], pts[[4, 9]], all_coords[[4, 9]], grid)
    assert ok2.tolist() == [False, False] and np.allclose(out2, flow_all[:, [4, 9]])


def test_cloth_blend_main_writes_a_blended_file_and_compares_an_env_build(tmp_path):
    """cloth_blend.main on a hand-made 3 × 3 Folding file: writes the blended flows (meta marked), refuses another
    task's file, and scores a file of the same resets built with surface=blend (here its own output: 0 px)."""
    cb = _load("cloth_blend")
    grid, d, t1 = 3, 2, 4
    rng = np.random.default_rng(0)
    body = np.tile(np.arange(grid * grid), (d, 2))  # two points on every particle
    local = np.zeros(body.shape + (3,), np.float32)
    local[:, 9:, 0] = 0.03  # the second point of each particle 3 cm off its centre
    flow = np.concatenate([rng.uniform(100, 300, (d, t1, body.shape[1], 2)), np.ones((d, t1, body.shape[1], 1))], -1)
    flow[:, :, 9:, :2] = flow[:, :, :9, :2] + 5.0  # a particle's points share its displacement
    init = np.array([[0.55, 0.05, 0.1, 0.0], [0.53, 0.04, -0.2, 1.0]], np.float32)

    def save(path, fl, overrides, task="folding"):
        meta = {"format_version": 2, "task": task, "embodiment": "arm", "env_overrides": overrides}
        np.savez(path, init=init, flow=fl.astype(np.float16), split=np.array([0, 1], np.int8), kp_local=local,
                 kp_body=body.astype(np.int16), kp_valid=np.ones(body.shape, bool),
                 subgoal_t=np.zeros(d, np.int32), meta=np.array(json.dumps(meta)))

    save(tmp_path / "p.npz", flow, {"grid": grid})
    rep = cb.main(cb.Args(demos=str(tmp_path / "p.npz"), out=str(tmp_path / "b.npz")))
    assert rep["demos"] == d and rep["grid"] == grid and rep["blended_share"] == 1.0
    out = np.load(tmp_path / "b.npz")
    assert json.loads(str(out["meta"]))["cloth_blend"] is True
    assert np.allclose(out["flow"][:, 0], flow[:, 0].astype(np.float16))  # the first frame is kept
    save(tmp_path / "e.npz", out["flow"].astype(np.float32), {"grid": grid, "surface": "blend"})
    rep = cb.main(cb.Args(demos=str(tmp_path / "p.npz"), out=str(tmp_path / "b2.npz"), compare=str(tmp_path / "e.npz")))
    assert rep["compare"]["env_vs_offline_mean_px"] < 0.1 and rep["compare"]["points"] > 0
    save(tmp_path / "q.npz", flow, {"grid": grid}, task="pouring")
    with pytest.raises(SystemExit, match="Folding"):
        cb.main(cb.Args(demos=str(tmp_path / "q.npz"), out=str(tmp_path / "x.npz")))
    with pytest.raises(SystemExit, match="surface=blend"):
        cb.main(cb.Args(demos=str(tmp_path / "p.npz"), out=str(tmp_path / "x.npz"), compare=str(tmp_path / "p.npz")))


def test_program_memory_reads_xla_figures_and_refuses_bad_batches():
    """experiments/program_memory.py's `analyse`: a compiled program's arguments, outputs, the outputs that reuse
    donated arguments and the temporaries, in GiB, and the peak they add up to (shapes alone: nothing runs)."""
    import jax
    import jax.numpy as jnp

    pm = _load("program_memory")
    x = jax.ShapeDtypeStruct((2**24,), jnp.float32)  # 64 MiB
    row = pm.analyse(jax.jit(lambda a: (a * 2.0, a.sum())).lower(x).compile())
    sixteenth = pytest.approx(0.0625, abs=1e-3)  # 64 MiB in GiB, rounded to 3 places
    assert row["arguments_gib"] == sixteenth and row["outputs_gib"] == sixteenth and row["aliased_gib"] == 0.0
    assert row["peak_gib"] == pytest.approx(row["arguments_gib"] + row["outputs_gib"] + row["temporaries_gib"],
                                            abs=2e-3)
    donated = pm.analyse(jax.jit(lambda a: a * 2.0, donate_argnums=0).lower(x).compile())
    assert donated["aliased_gib"] == sixteenth and donated["peak_gib"] < row["peak_gib"]
    with pytest.raises(SystemExit, match="--reset-batch: values >= 0"):
        pm.main(["--reset-batch", "-1", "--", "--preset", "quick"])
