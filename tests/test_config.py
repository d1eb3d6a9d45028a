"""Config tree and CLI argument handling: bad input stops at once with a message naming what is valid."""

import dataclasses
import os

import numpy as np
import pytest

from gfrl_jax import cli
from gfrl_jax.config import (
    GENERATOR_RESET_BATCH,
    PRESETS,
    SWEEPABLE,
    TrainConfig,
    num_chunks,
    parse_sweep,
    preset,
    replay_steps,
)


def test_presets_exist_and_are_frozen():
    for name in PRESETS:
        cfg = preset(name)
        assert isinstance(cfg, TrainConfig)
        with pytest.raises(dataclasses.FrozenInstanceError):
            cfg.num_envs = 3  # type: ignore[misc]


def test_unknown_preset_lists_valid():
    with pytest.raises(ValueError, match="quick, default, h100"):
        preset("fast")


@pytest.mark.parametrize(
    "field,value,needle",
    [("flow_scale", -1.0, "flow_scale"), ("num_envs", 0, "num_envs"), ("lr", 0.0, "lr"),
     ("num_keypoints", 100, "32, 64, 128"), ("stop_at_success", 1.5, "stop_at_success"),
     ("explore_noise_corr", 1.0, r"explore_noise_corr=1.0.*in \[0, 1\)"), ("explore_std_max", -0.5, "explore_std_max"),
     ("rot_weight", -0.1, "rot_weight=-0.1"), ("gate_floor", 1.5, r"gate_floor=1.5.*gate_floor"),
     ("subgoal_share", -0.1, r"subgoal_share=-0.1.*subgoal_share in \[0, 1\]"),
     ("reset_batch", -1, r"reset_batch=-1.*reset_batch an int >= 0")],
)
def test_invalid_values_raise(field, value, needle):
    with pytest.raises(ValueError, match=needle):
        TrainConfig(**{field: value})


def test_reset_batch_resolves_by_prior():
    assert TrainConfig().reset_batch_size == 0  # demo priors: every env at once
    assert TrainConfig(reset_batch=64).reset_batch_size == 64
    gen = TrainConfig(prior="generator", generator_dir="runs/gen")
    assert gen.reset_batch_size == GENERATOR_RESET_BATCH > 0
    assert dataclasses.replace(gen, reset_batch=32).reset_batch_size == 32


def test_replay_must_hold_two_episodes():
    with pytest.raises(ValueError, match="replay_capacity"):
        TrainConfig(num_envs=1000, replay_capacity=7000)


def test_parse_sweep():
    assert parse_sweep("") == {}
    assert parse_sweep("beta=0,0.75") == {"beta": (0.0, 0.75)}
    assert parse_sweep("beta=0.75,0,0; rnd_coef=0,0,0.1") == {"beta": (0.75, 0.0, 0.0), "rnd_coef": (0.0, 0.0, 0.1)}


@pytest.mark.parametrize("sweep, match", [
    ("gamma=0.9", ", ".join(SWEEPABLE)),
    ("lr=fast", "numbers"),
    ("beta=0,0.75;rnd_coef=0.1", "same number of values.*beta: 2, rnd_coef: 1"),
    ("beta=0;beta=1", "twice"),
    ("rnd_coef=-0.1", "rnd_coef values must be >= 0"),
    ("explore_std_max=-1", "explore_std_max values must be >= 0"),
    ("std_schedule_steps=0", "std_schedule_steps values must be >= 1"),
    ("explore_noise_corr=0,1", "explore_noise_corr values must be < 1"),
    ("explore_noise_corr=-0.5", "explore_noise_corr values must be >= 0"),
    ("rot_weight=1,-0.01", "rot_weight values must be >= 0"),
    ("gate_floor=0,1.2", "gate_floor values must be <= 1"),
    ("gate_floor=-0.1", "gate_floor values must be >= 0"),
    ("subgoal_share=0.5,2", "subgoal_share values must be <= 1"),
])
def test_parse_sweep_refuses(sweep, match):
    with pytest.raises(ValueError, match=match):
        parse_sweep(sweep)


def test_zipped_sweep_members():
    """Zipped names are one setting per position, each trained with every seed; RND is carried iff some
    rnd_coef > 0."""
    from gfrl_jax.run import members

    cfg = TrainConfig(num_seeds=2, sweep="beta=0.75,0,0;rnd_coef=0,0,0.1")
    assert cfg.rnd_enabled and not TrainConfig().rnd_enabled
    assert not TrainConfig(sweep="beta=0.75,0;rnd_coef=0,0").rnd_enabled
    desc, hps, keys = members(cfg)
    assert [(d["beta"], d["rnd_coef"], d["seed"]) for d in desc] == [
        (0.75, 0.0, 0), (0.75, 0.0, 1), (0.0, 0.0, 0), (0.0, 0.0, 1), (0.0, 0.1, 0), (0.0, 0.1, 1)]
    assert desc[4]["value"] == "beta=0;rnd_coef=0.1" and desc[4]["sweep"] == "beta;rnd_coef"
    np.testing.assert_allclose(np.asarray(hps.rnd_coef), [0, 0, 0, 0, 0.1, 0.1], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(hps.lr), cfg.lr, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(hps.std_schedule_steps), cfg.agent.std_schedule_steps)
    assert keys.shape[0] == 6 and (np.asarray(keys[0]) == np.asarray(keys[2])).all()  # seed s: the same key
    single, _, _ = members(TrainConfig(num_seeds=1, sweep="beta=0,0.75"))
    assert [d["value"] for d in single] == [0.0, 0.75]  # one name: the value itself, as before
    assert cfg.num_members == len(desc) == 6 and TrainConfig(num_seeds=3).num_members == 3


def test_derived_values_are_pure_functions():
    cfg = TrainConfig(num_envs=100, replay_capacity=100 * 500, total_env_steps=100 * 100 * 5, episodes_per_chunk=2)
    assert replay_steps(cfg) == 500
    assert num_chunks(cfg, 100) == 3  # 5 episodes of 100 steps, 2 per chunk → ceil(2.5)
    assert cfg.num_envs == 100  # nothing written back


def test_cli_unknown_command_and_preset(capsys):
    assert cli.main(["fly"]) == 2
    assert "build-demos, train, eval, render" in capsys.readouterr().err
    assert cli.main(["train", "--preset", "turbo"]) == 2
    assert "valid presets: quick, default, h100" in capsys.readouterr().err


def test_cli_build_demos_checks_env_overrides(capsys, tmp_path):
    """A bad task setting stops `gfrl build-demos` before any rollout, naming the valid values."""
    out = str(tmp_path / "d.npz")
    assert cli.main(["build-demos", "--task", "pouring", "--num-demos", "2", "--out", out,
                     "--env-overrides", "subgoal=pinch"]) == 2
    assert "subgoal must be one of ('lift', 'grasp')" in capsys.readouterr().err
    assert not os.path.exists(out)


def test_cli_bad_value_is_reported(capsys):
    with pytest.raises(SystemExit) as e:  # tyro reports the config's ValueError and exits with 2
        cli.main(["train", "--preset", "quick", "--flow-scale", "-3"])
    assert e.value.code == 2
    out = capsys.readouterr()
    assert "flow_scale" in out.err + out.out


def test_out_of_device_memory_says_what_to_lower(capsys, monkeypatch):
    """An XLA RESOURCE_EXHAUSTED in a run stops with what to lower (`run.out_of_memory_advice`); other errors
    pass through unchanged."""
    from gfrl_jax import run as grun

    def oom(cfg, progress):
        raise RuntimeError("RESOURCE_EXHAUSTED: Out of memory while trying to allocate 69524914176 bytes.")

    monkeypatch.setattr(grun, "_train", oom)
    code = cli.main(["train", "--preset", "quick", "--num-seeds", "3", "--sweep", "beta=0.75,0",
                     "--reset-batch", "4"])
    err = capsys.readouterr().err
    assert code == 3 and "out of device memory" in err and "6 member(s) × 16 envs" in err
    assert "4 envs of a member at a time" in err and "--reset-batch" in err and "69524914176 bytes" in err
    cfg = TrainConfig(prior="generator", generator_dir="runs/gen", num_envs=2048)
    assert f"{GENERATOR_RESET_BATCH} envs of a member at a time" in grun.out_of_memory_advice(cfg)
    assert "every env at once" in grun.out_of_memory_advice(TrainConfig())

    def bug(cfg, progress):
        raise KeyError("not memory")

    monkeypatch.setattr(grun, "_train", bug)
    with pytest.raises(KeyError, match="not memory"):
        grun.train(TrainConfig())


def test_eval_generator_files_are_named_by_their_sampler_options():
    """Evaluations with other sampler settings write other files instead of overwriting the default one."""
    base = cli.EvalGeneratorArgs(run_dir="r", demos=("d.npz",))
    assert cli.eval_tag(base) == "heldout"
    tags = {cli.eval_tag(dataclasses.replace(base, **kw)) for kw in (
        {}, {"paraphrase": True}, {"sample_average": 4}, {"temperature": 0.0}, {"temperature": 0.5},
        {"sample_steps": 20}, {"split": "train"}, {"paraphrase": True, "sample_average": 4})}
    assert len(tags) == 8
    assert cli.eval_tag(dataclasses.replace(base, split="train", temperature=0.5, sample_average=4)) == (
        "train_temperature0.5_average4")
    assert cli.eval_tag(dataclasses.replace(base, instruction="Fold the cloth, please!")) == (
        "heldout_text-Fold-the-cloth-please")
    assert cli.eval_tag(dataclasses.replace(base, instruction=" ")) == "heldout_text-none"  # a blank instruction
    # the files go to the run folder, or to --out-dir (a recorded run folder's figures kept); --png wins
    j = os.path.join
    assert cli.eval_paths(base) == (j("r", "eval_heldout.json"), j("r", "eval_heldout_examples.csv"),
                                    j("r", "flows_heldout.png"))
    other = dataclasses.replace(base, out_dir="o", scenes="worst", split="train")
    assert cli.eval_paths(other) == (j("o", "eval_train.json"), j("o", "eval_train_examples.csv"),
                                     j("o", "flows_train_worst.png"))
    assert cli.eval_paths(dataclasses.replace(other, png="f.png"))[2] == "f.png"


def test_run_logger_keeps_nan_in_the_csv_and_out_of_tensorboard(tmp_path, caplog):
    """A chunk without carries logs NaN `flow/carry_*` means: the CSV keeps them, TensorBoard is not given them
    (tensorboardX would warn on every write)."""
    import csv
    import logging

    from gfrl_jax.run import RunLogger

    log = RunLogger(str(tmp_path), [{"seed": 0, "value": None}, {"seed": 1, "value": None}])
    with caplog.at_level(logging.WARNING):
        log.log(0, 100, 1.0, {"flow/carry_offset": np.array([np.nan, 2.0]), "eval/success": np.array([0.5, 1.0])})
    assert not [r for r in caplog.records if "NaN" in r.getMessage()]
    with open(tmp_path / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert np.isnan(float(rows[0]["flow/carry_offset"])) and float(rows[1]["flow/carry_offset"]) == 2.0
    assert [float(r["eval/success"]) for r in rows] == [0.5, 1.0]


def test_scene_override_from_a_mapping():
    """`--env-overrides 'scene={"iterations": 3}'` arrives as a dict: it becomes the task's scene config with
    those fields replaced, and a wrong key or value is refused naming what is valid."""
    import envs
    from envs.metaworld.scene import MetaWorldSceneConfig
    from envs.scene import SceneConfig
    from gfrl_jax.run import parse_overrides

    arm = envs.default_config("pick_place")
    got = dataclasses.replace(arm, **parse_overrides(('scene={"iterations": 3, "arm_kv": [1, 2, 3, 4, 5, 6]}',)))
    assert got.scene == SceneConfig(iterations=3, arm_kv=(1, 2, 3, 4, 5, 6)) and hash(got) == hash(got)
    # a mapping changes the task's own default: Folding's scene is CG at 20 iterations, and stays CG
    fold = envs.default_config("folding")
    assert (fold.scene.solver, fold.scene.iterations) == ("cg", 20)
    assert dataclasses.replace(fold, scene={"iterations": 30}).scene == SceneConfig(solver="cg", iterations=30)
    assert dataclasses.replace(fold, scene={"solver": "newton", "iterations": 5}).scene == SceneConfig()
    assert dataclasses.replace(arm, scene=SceneConfig(timestep=0.005)).scene.timestep == 0.005
    mw = dataclasses.replace(envs.default_config("door_close"), scene={"weld_solref": [0.01, 1.0]})
    assert mw.scene == MetaWorldSceneConfig(weld_solref=(0.01, 1.0))
    with pytest.raises(ValueError, match="unknown scene field.*'iters'.*valid: arm_kp, arm_kv"):
        dataclasses.replace(arm, scene={"iters": 3})
    with pytest.raises(ValueError, match="scene must be a SceneConfig or a mapping"):
        dataclasses.replace(arm, scene=3)
    with pytest.raises(ValueError, match="arm_kp must be 6 numbers"):
        dataclasses.replace(arm, scene={"arm_kp": [1, 2]})
    with pytest.raises(ValueError, match="iterations must be a positive int"):
        SceneConfig(iterations=0)
    with pytest.raises(ValueError, match="timestep must be > 0"):
        dataclasses.replace(mw, scene={"timestep": -1.0})
    with pytest.raises(ValueError, match=r"solver must be one of \('newton', 'cg'\), got 'pgs'"):
        dataclasses.replace(arm, scene={"solver": "pgs"})
    with pytest.raises(ValueError, match="solver must be one of"):
        dataclasses.replace(mw, scene={"solver": "Newton"})
    assert dataclasses.replace(arm, scene={"solver": "cg"}).scene.solver == "cg"


def test_scene_solver_reaches_the_model():
    """The scene's ``solver`` is what MuJoCo compiles: the preamble's option, read back from an MjModel."""
    import mujoco

    from envs import mjcf

    got = {}
    for name in mjcf.VALID_SOLVERS:
        xml = mjcf.preamble("t", 0.01, 7, 3, solver=name) + "<worldbody/></mujoco>"
        m = mujoco.MjModel.from_xml_string(xml)
        got[name] = (int(m.opt.solver), m.opt.iterations, m.opt.ls_iterations)
    assert got == {"newton": (int(mujoco.mjtSolver.mjSOL_NEWTON), 7, 3), "cg": (int(mujoco.mjtSolver.mjSOL_CG), 7, 3)}
    with pytest.raises(ValueError, match="solver must be one of"):
        mjcf.preamble("t", 0.01, 7, 3, solver="pgs")


def test_h100_preset_is_the_measured_pick_place_run():
    """README's GPU command (`--preset h100 --rot-weight 0.001`) is the config of the run that met issue 2's target
    (RESULTS.md), but for the run's own stop/wall/folder flags and the checkpoint cadence (bookkeeping: the
    preset now checkpoints every 4 chunks for `--resume`, the run only at its end)."""
    import os

    from gfrl_jax.evaluate import load_config

    run = os.path.join(os.path.dirname(__file__), os.pardir, "results",
                       "h100_2026-12-22_pick_place_c10000_subgoal_explore05_corr09_rotw0001")
    measured, _ = load_config(run)
    assert dataclasses.replace(preset("h100"), task="pick_place", rot_weight=0.001) == preset("h100", "pick_place")
    ours = cli.train_config(["--preset", "h100", "--task", "pick_place"])  # the task's λ = 0.001 without the flag
    differ = {f.name for f in dataclasses.fields(TrainConfig) if getattr(measured, f.name) != getattr(ours, f.name)}
    assert differ == {"stop_at_success", "max_wall_s", "run_dir", "checkpoint_every"}


def test_task_choices_apply_under_the_flags_given(capsys):
    """A task's measured reward choices replace the preset's values; a flag on the command line still wins, and
    tasks without choices get the preset unchanged."""
    import envs
    from gfrl_jax.config import TASK_CHOICES

    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    for task, choices in TASK_CHOICES.items():
        assert task in envs.TASKS and set(choices) <= fields, (task, choices)
    assert TASK_CHOICES["coffee_push"] == {"flow_scale": 625.0}
    for name in PRESETS:
        assert preset(name, "coffee_push") == dataclasses.replace(preset(name), task="coffee_push", flow_scale=625.0)
        assert preset(name, "opening") == dataclasses.replace(preset(name), task="opening")
    cfg = cli.train_config(["--task", "coffee_push", "--preset", "quick", "--num-envs", "8"])
    assert (cfg.flow_scale, cfg.num_envs, cfg.rot_weight) == (625.0, 8, 1.0)
    assert "coffee_push: its choices" in capsys.readouterr().out
    assert cli.train_config(["--task", "coffee_push", "--flow-scale", "2500"]).flow_scale == 2500.0
    assert cli.train_config(["--task", "pick_place", "--rot-weight", "1"]).rot_weight == 1.0
    assert cli.train_config(["--task", "door_close", "--preset", "h100"]) == preset("h100", "door_close")
    assert preset("h100", "door_close").flow_scale == preset("h100").flow_scale == 10_000.0
    assert cli.train_config(["--task=pick_place"]).rot_weight == 0.001  # the `=` form; the last --task given wins
    assert cli.train_config(["--task", "coffee_push", "--task", "opening"]) == preset("default", "opening")
    helps = []
    for argv in (["--help"], ["--task", "coffee_push", "--help"]):  # --help shows the defaults the run will use
        capsys.readouterr()
        with pytest.raises(SystemExit):
            cli.train_config(argv)
        helps.append(capsys.readouterr().out)
    assert "625.0" not in helps[0] and "625.0" in helps[1]


def test_task_env_overrides_merge_with_the_ones_given(capsys):
    """A task's env overrides (StickPull's observation and per-object flow) come with its preset; an
    `--env-overrides` item replaces the task's item of the same field only, and is appended otherwise."""
    from gfrl_jax.config import merge_overrides

    assert merge_overrides(("a=1", "b=2"), ("b=3", "c=4")) == ("a=1", "b=3", "c=4")
    assert merge_overrides(("a=1",), ()) == ("a=1",) and merge_overrides((), ("a = 2",)) == ("a = 2",)
    task = ("convention=project_state", "flow_objects=each")
    assert preset("h100", "stick_pull").env_overrides == task and preset("h100", "stick_pull").flow_scale == 625.0
    assert preset("quick", "assembly").env_overrides == ("convention=project_state",)
    assert cli.train_config(["--task", "stick_pull", "--preset", "quick"]).env_overrides == task
    assert "env_overrides=convention=project_state flow_objects=each" in capsys.readouterr().out
    cfg = cli.train_config(["--task", "stick_pull", "--env-overrides", "flow_objects=together", "subgoal=grasp"])
    assert cfg.env_overrides == ("convention=project_state", "flow_objects=together", "subgoal=grasp")
    assert cli.train_config(["--task", "door_close", "--env-overrides", "subgoal=grasp"]).env_overrides == (
        "subgoal=grasp",)


def test_wall_budget_stops_before_a_chunk_that_would_pass_it():
    from gfrl_jax.run import past_budget

    assert not past_budget(300.0, 60.0, 420.0)  # the next chunk ends at 360 s: go on
    assert past_budget(370.0, 60.0, 420.0)  # it would end at 430 s: stop now, inside the budget
    assert past_budget(360.0, 60.0, 420.0)  # ends exactly at the budget: stop
    assert not past_budget(1e6, 60.0, 0.0)  # 0: no budget


def test_resume_mismatch_names_what_changed():
    """`--resume` compares the given config with the run's saved one: budgets may change, learning settings may
    not (named, dotted for nested configs), and a field the saved file lacks (older code) is skipped."""
    import json

    from gfrl_jax.run import resume_mismatch

    cfg = preset("quick", "coffee_push")
    saved = json.loads(json.dumps(dataclasses.asdict(cfg), default=str))
    assert resume_mismatch(saved, cfg) == []
    later = dataclasses.replace(cfg, max_wall_s=400.0, total_env_steps=10**7, resume=True, eval_every=5)
    assert resume_mismatch(saved, later) == []
    other = dataclasses.replace(cfg, flow_scale=10_000.0, agent=dataclasses.replace(cfg.agent, hidden_dim=64))
    assert resume_mismatch(saved, other) == ["agent.hidden_dim: 256 -> 64", "flow_scale: 625.0 -> 10000.0"]
    del saved["flow_scale"]
    assert resume_mismatch(saved, other) == ["agent.hidden_dim: 256 -> 64"]


def test_cli_resume_takes_the_runs_saved_config(tmp_path, capsys):
    """`gfrl train --run-dir X --resume` continues X as it was started (its config.json is the base, not the
    preset); a budget flag goes over it, and a flag that changes the learning is what `train` then refuses."""
    import json

    from gfrl_jax.run import resume_mismatch

    started = dataclasses.replace(preset("quick", "coffee_push"), run_dir=str(tmp_path), num_seeds=2, beta=0.5,
                                  env_overrides=("subgoal=contact",))
    with open(tmp_path / "config.json", "w") as f:
        json.dump({"config": dataclasses.asdict(started)}, f, default=str)
    cfg = cli.train_config(["--run-dir", str(tmp_path), "--resume", "--max-wall-s", "60"])
    assert cfg == dataclasses.replace(started, resume=True, max_wall_s=60.0)
    assert "with the config it was started with" in capsys.readouterr().out
    changed = cli.train_config(["--run-dir", str(tmp_path), "--resume", "--beta", "0.75"])
    assert resume_mismatch(json.loads(json.dumps(dataclasses.asdict(started), default=str)), changed) == [
        "beta: 0.5 -> 0.75"]
    fresh = cli.train_config(["--run-dir", str(tmp_path / "new"), "--resume"])  # no run there: train() says so
    assert fresh.task == "pick_place" and fresh.resume


def test_a_bad_task_or_override_stops_before_the_demo_build(tmp_path, capsys):
    """`run.ensure_demos` (the first thing `gfrl train` does with a missing dataset) checks the task and the env
    overrides first: no "building demos" line, no file, the message naming what is valid."""
    from gfrl_jax.config import DemoConfig
    from gfrl_jax.run import ensure_demos

    path = str(tmp_path / "demos.npz")
    for fields, match in (({"task": "pick_n_place"}, "unknown task 'pick_n_place'; valid tasks: pick_place"),
                          ({"task": "pouring", "env_overrides": ("subgoal=pinch",)}, "subgoal must be one of"),
                          ({"task": "opening", "env_overrides": ("handel=1",)}, r"unknown override\(s\) \['handel'\]")):
        with pytest.raises(ValueError, match=match):
            ensure_demos(TrainConfig(demos=DemoConfig(path=path), **fields), progress=False)
        assert not os.path.exists(path) and "building" not in capsys.readouterr().out
