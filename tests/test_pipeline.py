"""End to end on the CPU with tiny shapes: build demos → train 2 vmapped seeds × 2 zipped settings (GenFlowRL's β
with no RND, and the RND baseline) → resume → eval → render.

One module-scoped run shares its compiled functions (and the persistent compilation cache) across tests.
"""

import csv
import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gfrl_jax import demos as gdemos
from gfrl_jax.agent.drqv2 import AgentConfig
from gfrl_jax.agent.rnd import RNDConfig
from gfrl_jax.config import DemoConfig, TrainConfig
from gfrl_jax.run import train

NUM_ENVS = 4
HORIZON = 20  # short episodes keep CPU physics cheap; the expert needs ~100 steps, so demos may fail


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return tmp_path_factory.mktemp("pipeline")


@pytest.fixture(scope="module")
def demo_path(workdir):
    path = str(workdir / "pp.npz")
    gdemos.build_demos("pick_place", num_demos=8, out_path=path, batch=8, heldout_fraction=0.25, progress=False,
                       env_overrides={"episode_length": HORIZON}, keep_failures=True)
    return path


@pytest.fixture(scope="module")
def tiny_cfg(workdir, demo_path):
    return TrainConfig(
        num_envs=NUM_ENVS,
        num_seeds=2,
        total_env_steps=NUM_ENVS * HORIZON * 2,
        episodes_per_chunk=1,
        batch_size=32,
        replay_capacity=NUM_ENVS * HORIZON * 4,
        eval_every=1,
        eval_episodes=4,
        checkpoint_every=1,
        num_keypoints=32,
        env_overrides=(f"episode_length={HORIZON}",),
        agent=AgentConfig(hidden_dim=32, feature_dim=16),
        # GenFlowRL and the RND baseline as members of one program; the RND path trains, checkpoints, resumes
        # ... and the RND members' exploration σ decays over 2 episodes (sweepable std_schedule_steps), with the
        # mixed-exploration floor spread over their envs, exploration noise correlated in time and eq. 4's rotation
        # channel down-weighted (a traced λ)
        sweep=(f"beta=0.75,0;rnd_coef=0,0.1;std_schedule_steps=3e6,{NUM_ENVS * HORIZON * 2};explore_std_max=0,0.6;"
               "explore_noise_corr=0,0.9;rot_weight=1,0.01"),
        rnd=RNDConfig(hidden_dim=16, out_dim=8),
        demos=DemoConfig(path=demo_path),
        run_dir=str(workdir / "run"),
    )


@pytest.fixture(scope="module")
def first_run(tiny_cfg):
    return train(tiny_cfg, progress=False)


def test_demo_dataset_format(demo_path):
    data, meta = gdemos.load_demos(demo_path)
    d = len(data["init"])
    assert d >= 2 and meta["task"] == "pick_place" and meta["format_version"] == gdemos.FORMAT_VERSION
    assert data["flow"].shape == (d, meta["episode_length"] + 1, 128, 3)
    assert set(np.unique(data["split"])) <= {0, 1} and (data["split"] == 1).any() and (data["split"] == 0).any()
    bank, _ = gdemos.load_bank(demo_path, "all")
    assert bank.prior.rotation.shape == (d, HORIZON + 1)
    # the prior is the δ-flow of the stored flow (eqs. 1–2, frame 0 reference)
    np.testing.assert_allclose(np.asarray(bank.prior.translation[:, 0]), 0.0, atol=1e-4)


def test_per_object_prior_and_the_envs_that_need_it(demo_path):
    """``load_bank(per_object=True)``: each object body's δ-flow apart (eqs. 1–2 in NumPy over its own points);
    PickNPlace's mug is one body, so its one object's prior is the all-point prior. An env with
    ``flow_objects="each"`` takes only such a bank and no generator."""
    import envs

    data, _ = gdemos.load_demos(demo_path)
    bank, _ = gdemos.load_bank(demo_path, "all", num_keypoints=32, per_object=True)
    g = int(data["kp_body"][:, :32].max()) + 1
    assert bank.num_objects == g and bank.object_prior.rotation.shape == (len(data["init"]), g, HORIZON + 1)
    vis = data["flow"][..., :32, 2] > 0.5
    uv = data["flow"][..., :32, :2].astype(np.float64)
    for i in range(min(len(data["init"]), 3)):
        for t in (HORIZON // 2, HORIZON):
            for k in range(g):
                w = vis[i, t] & vis[i, 0] & (data["kp_body"][i, :32] == k)
                if w.any():
                    want = uv[i, t][w].mean(0) - uv[i, 0][w].mean(0)
                    np.testing.assert_allclose(np.asarray(bank.object_prior.translation[i, k, t]), want, atol=0.05)
    if g == 1:
        np.testing.assert_allclose(np.asarray(bank.object_prior.vector()[:, 0]), np.asarray(bank.prior.vector()),
                                   rtol=1e-5, atol=1e-3)
    one = jax.tree_util.tree_map(np.asarray, bank.take_object_prior(1))
    np.testing.assert_array_equal(one.rotation, np.asarray(bank.object_prior.rotation[1]))
    plain, _ = gdemos.load_bank(demo_path, "all", num_keypoints=32)
    assert plain.object_prior is None and plain.num_objects == 0
    with pytest.raises(ValueError, match="per_object=True"):
        plain.take_object_prior(0)
    each = envs.make("pick_place", episode_length=HORIZON, num_keypoints=32, flow_objects="each")
    assert each.with_bank(bank).bank is bank
    with pytest.raises(ValueError, match=r"per_object=True"):
        each.with_bank(plain)
    with pytest.raises(ValueError, match="a generated prior is one"):
        each.with_generator(object())
    with pytest.raises(ValueError, match="flow_objects must be one of together, each"):
        envs.config("pick_place", flow_objects="both")


def test_demo_keypoints_are_tracked_again_at_reset(demo_path):
    """A dataset stores each demo's keypoints (format 2); the demo-conditioned env tracks those same points, so at
    reset its first frame is the demo's first frame, point for point, and its visibility mask is the demo's
    (on the object and moving: the motion filter's points)."""
    import envs

    data, _ = gdemos.load_demos(demo_path)
    d = len(data["init"])
    assert data["kp_local"].shape == (d, 128, 3) and data["kp_body"].shape == data["kp_valid"].shape == (d, 128)
    # the motion filter's mask is the flow's: a point counts in the flow at some frame only if it is kept
    assert not np.any((data["flow"][..., 2] > 0.5).any(axis=1) & ~data["kp_valid"])
    with pytest.raises(ValueError, match=r"128 keypoints .*num_keypoints = 32.*load_bank\(.*num_keypoints=32\)"):
        envs.make("pick_place", episode_length=HORIZON, num_keypoints=32).with_bank(gdemos.load_bank(demo_path)[0])
    bank, _ = gdemos.load_bank(demo_path, "all", num_keypoints=32)
    # its prior is the δ-flow of the 32 tracked points' flow (eqs. 1–2 in NumPy): their centroid, not all 128's
    vis = data["flow"][..., :32, 2] > 0.5
    uv = data["flow"][..., :32, :2].astype(np.float64)
    for i in range(min(d, 3)):
        for t in (0, HORIZON // 2, HORIZON):
            if vis[i, t].any():
                np.testing.assert_allclose(np.asarray(bank.prior.centroid[i, t]), uv[i, t][vis[i, t]].mean(0),
                                           atol=0.05)
    env = envs.make("pick_place", episode_length=HORIZON, num_keypoints=32).with_bank(bank)
    assert bank.has_keypoints and max(np.asarray(bank.kp_body).max(), 0) < len(env.object_body_ids)
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(3), 6))
    for i in range(6):
        demo = int(states.info["demo_index"][i])
        np.testing.assert_array_equal(np.asarray(states.info["kp"].local[i]), data["kp_local"][demo, :32])
        np.testing.assert_array_equal(np.asarray(states.info["kp"].valid[i]), data["kp_valid"][demo, :32])
        seen = np.asarray(states.info["kp_vis0"][i]) > 0.5
        np.testing.assert_array_equal(seen, data["flow"][demo, 0, :32, 2] > 0.5)
        uv0 = np.asarray(states.info["kp_uv0"][i])[seen]
        np.testing.assert_allclose(uv0, data["flow"][demo, 0, :32, :2].astype(np.float32)[seen], atol=0.25)


def test_demos_built_under_other_env_overrides_are_refused(demo_path, tiny_cfg, workdir):
    """A dataset records the env overrides it was built with (the subgoal test sets its `subgoal_t`); a run with
    other overrides stops before compiling anything, naming both and the way out."""
    meta = gdemos.read_meta(demo_path)
    assert meta["env_overrides"] == {"episode_length": HORIZON}
    assert meta["device"] == jax.devices()[0].device_kind  # where it was built (datasets may be carried elsewhere)
    other = dataclasses.replace(tiny_cfg, env_overrides=(f"episode_length={HORIZON}", "subgoal=grasp"),
                                run_dir=str(workdir / "refused"))
    with pytest.raises(ValueError, match=r"built with env overrides .*episode_length.*--demos.path"):
        train(other, progress=False)
    # overrides that change only the reward (gfrl_jax.demos.REWARD_ONLY_OVERRIDES) do not make the demos another's
    from gfrl_jax.run import ensure_demos

    same = dataclasses.replace(tiny_cfg, env_overrides=(f"episode_length={HORIZON}", "flow_gate=lift",
                                                        "rot_weight=0.02", "time_alignment=progress"))
    assert ensure_demos(same, progress=False) == demo_path


def test_a_dataset_of_another_moving_filter_is_refused(demo_path, tiny_cfg, tmp_path):
    """A dataset built under another moving filter than its task's (CoffeePush's demos were built at 50 px before
    its 15 px) keeps other keypoints: a run refuses it, naming both thresholds and the way out."""
    import json

    from gfrl_jax.run import ensure_demos

    with np.load(demo_path) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["meta"]))
    assert meta["motion_threshold_px"] == 50.0 and "demos_without_motion" in meta
    meta["motion_threshold_px"] = 20.0
    arrays["meta"] = np.array(json.dumps(meta))
    other = str(tmp_path / "filter20.npz")
    np.savez(other, **arrays)
    cfg = dataclasses.replace(tiny_cfg, demos=dataclasses.replace(tiny_cfg.demos, path=other))
    with pytest.raises(ValueError, match=r"built with a 20 px moving filter, pick_place's is 50 px.*--demos.path"):
        ensure_demos(cfg, progress=False)


def test_a_dataset_of_another_size_is_named(demo_path, tiny_cfg, capsys):
    """A run that finds a dataset built from another number of expert resets than its demos.num_demos uses it and
    says so (a benchmark's 128 demos once stood in for a run's 2048 unnoticed)."""
    from gfrl_jax.run import ensure_demos

    attempted = gdemos.read_meta(demo_path)["attempted"]
    same = dataclasses.replace(tiny_cfg, demos=dataclasses.replace(tiny_cfg.demos, num_demos=attempted))
    assert ensure_demos(same) == demo_path
    out = capsys.readouterr().out
    assert f"({attempted} expert resets" in out and "warning" not in out
    more = dataclasses.replace(tiny_cfg, demos=dataclasses.replace(tiny_cfg.demos, num_demos=attempted + 1))
    assert ensure_demos(more) == demo_path
    out = capsys.readouterr().out
    assert f"built from {attempted} expert resets, the config asks for {attempted + 1}" in out
    assert "--demos.path NEW.npz" in out


def test_run_folder_and_seeds_differ(first_run, tiny_cfg):
    run_dir = tiny_cfg.run_dir
    for name in ("config.json", "metrics.csv", "curve.png", "summary.json"):
        assert os.path.exists(os.path.join(run_dir, name)), name
    with open(os.path.join(run_dir, "metrics.csv")) as f:
        rows = list(csv.DictReader(f))
    assert {r["member"] for r in rows} == {"0", "1", "2", "3"}
    last = [r for r in rows if r["chunk"] == "2"]
    assert len(last) == 4
    # two vmapped seeds must learn different things (PureJaxRL once fed every seed the same key)
    assert last[0]["train/critic_loss"] != last[1]["train/critic_loss"]
    assert [m["beta"] for m in first_run["members"]] == [0.75, 0.75, 0.0, 0.0]
    assert [m["rnd_coef"] for m in first_run["members"]] == [0.0, 0.0, 0.1, 0.1]
    assert [m["rot_weight"] for m in first_run["members"]] == [1.0, 1.0, 0.01, 0.01]
    for r in rows:
        assert 0.0 <= float(r["train/reward"]) <= 1.0
        assert np.isfinite(float(r["train/critic_loss"]))
        assert float(r["train/rnd_bonus"]) > 0 and np.isfinite(float(r["train/rnd_loss"]))
        learned, task_r = float(r["train/reward_learned"]), float(r["train/reward"])
        if r["member"] in ("0", "1"):  # rnd_coef = 0: the program's RND network adds nothing to their reward
            assert learned == pytest.approx(task_r, abs=1e-6)
        else:  # the RND baseline learns from eq. 5 (β = 0) plus 0.1 × the bonus
            assert learned == pytest.approx(task_r + 0.1 * float(r["train/rnd_bonus"]), rel=1e-4)
        # the logged eq. 5 terms are the member's (its β, λ), not the env's: they sum to the reward it learns from
        assert float(r["reward/total"]) == pytest.approx(task_r, abs=1e-5)
        if r["member"] in ("2", "3"):  # β = 0
            assert float(r["reward/flow"]) == 0.0
    # σ follows each member's own linear(1.0 → 0.1) schedule (the mean over each chunk's vector steps); the acting
    # σ of env i is max(σ, explore_std_max · i / (E − 1))
    for r in rows:
        rnd_member = r["member"] in ("2", "3")
        dur, floor_max = (NUM_ENVS * HORIZON * 2, 0.6) if rnd_member else (3e6, 0.0)
        steps = ((int(r["chunk"]) - 1) * HORIZON + np.arange(HORIZON)) * NUM_ENVS
        sigma = 1.0 - 0.9 * np.clip(steps / dur, 0.0, 1.0)
        assert float(r["train/std"]) == pytest.approx(sigma.mean(), rel=1e-5), (r["chunk"], r["member"])
        act = np.maximum(sigma[:, None], floor_max * np.linspace(0, 1, NUM_ENVS)[None])
        assert float(r["train/act_std"]) == pytest.approx(act.mean(), rel=1e-5), (r["chunk"], r["member"])
    # the acting noise: i.i.d. (DrQv2) for ρ = 0, lag-1 autocorrelation ≈ 0.9 for the members with ρ = 0.9
    assert [m["explore_noise_corr"] for m in first_run["members"]] == [0.0, 0.0, 0.9, 0.9]
    for r in rows:
        corr = float(r["train/noise_corr"])
        assert (corr > 0.6) if r["member"] in ("2", "3") else (abs(corr) < 0.3), (r["member"], corr)
    late = next(r for r in rows if r["member"] == "2" and r["chunk"] == "2")  # σ(t) decays 0.55 → 0.1 here
    assert float(late["train/act_std"]) > float(late["train/std"]) + 0.05  # the floor acted
    assert len(first_run["eval_success"]) == 4
    assert all(0.0 <= s <= 1.0 for s in first_run["eval_success"])
    assert len(first_run["eval_subgoal_any"]) == 4
    assert all(0.0 <= s <= 1.0 for s in first_run["eval_subgoal_any"])


def test_resume_continues_from_checkpoint(first_run, tiny_cfg):
    path = os.path.join(tiny_cfg.run_dir, "metrics.csv")
    with open(path) as f:
        before = list(csv.DictReader(f))
    wall2 = max(float(r["wall_s"]) for r in before)
    # a run killed after logging chunk 3 but before checkpointing it: the resume repeats chunk 3, once
    with open(path, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(before[0]))
        w.writerows([{**r, "chunk": "3", "wall_s": "1e6"} for r in before if r["chunk"] == "2"])
    cfg = dataclasses.replace(tiny_cfg, total_env_steps=NUM_ENVS * HORIZON * 3, resume=True)
    with pytest.raises(ValueError, match=r"another config.*Differs: flow_scale: .* -> 123\.0"):  # before any work
        train(dataclasses.replace(cfg, flow_scale=123.0), progress=False)
    s = train(cfg, progress=False)
    assert s["env_steps_per_member"] == NUM_ENVS * HORIZON * 3
    with open(path) as f:
        rows = list(csv.DictReader(f))
    assert sorted(int(r["chunk"]) for r in rows) == [1] * 4 + [2] * 4 + [3] * 4  # nothing lost, nothing repeated
    # the wall-clock goes on from the first call's: chunk 3's rows and the summary count both calls
    wall3 = {float(r["wall_s"]) for r in rows if r["chunk"] == "3"}
    assert len(wall3) == 1 and wall2 < wall3.pop() < 1e6
    assert s["wall_s"] == pytest.approx(wall2 + s["wall_s_call"], abs=0.2)
    # the finished run resumed again (a call cut off after training, in its rollouts): nothing trains, nothing is
    # logged, and the summary is the run's own (its last chunk's evaluation, the same key), not an empty one
    again = train(cfg, progress=False)
    assert again["env_steps_per_member"] == s["env_steps_per_member"] and again["train_env_steps_per_s"] is None
    assert again["eval_success"] == s["eval_success"] and again["eval_subgoal_any"] == s["eval_subgoal_any"]
    assert len(again["eval_success"]) == 4 and again["wall_s"] == s["wall_s"]
    assert again["compile_s"]["chunk"] == 0.0  # its training chunk is lowered (the eval's cache key), not compiled
    with open(path) as f:
        assert list(csv.DictReader(f)) == rows
    with open(os.path.join(tiny_cfg.run_dir, "summary.json")) as f:
        assert json.load(f)["eval_success"] == s["eval_success"]


def test_resumed_log_keeps_the_first_calls_time_to(tmp_path, monkeypatch):
    """`RunLogger.resume_from` drops rows past the checkpoint and recovers the thresholds already crossed, with
    the env steps and wall-clock of the first chunk where every member's evaluation reached them."""
    from gfrl_jax.run import SUCCESS_THRESHOLDS, RunLogger

    members = [{"seed": 0, "value": ""}, {"seed": 1, "value": ""}]
    succ = {1: (0.5, 0.92), 2: (0.91, 0.97), 3: (0.99, 0.96)}  # chunk -> (member 0, member 1)

    def resume(chunk, unevaluated=()):
        rows = [{"chunk": c, "env_steps": 100 * c, "wall_s": 10.0 * c, "member": m, "seed": m, "sweep_value": "",
                 "eval/success": "" if (c, m) in unevaluated else succ[c][m]} for c in (1, 2, 3) for m in (0, 1)]
        with open(tmp_path / "metrics.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        log = RunLogger(str(tmp_path), members, write=False)
        wall, hit = log.resume_from(chunk, SUCCESS_THRESHOLDS)
        return wall, hit, sorted({int(r["chunk"]) for r in log.rows})

    at = {c: {"env_steps": 100 * c, "wall_s": 10.0 * c} for c in (1, 2, 3)}
    assert resume(2) == (20.0, {0.9: at[2]}, [1, 2])  # chunk 3 (past the checkpoint) is dropped
    assert resume(3) == (30.0, {0.9: at[2], 0.95: at[3]}, [1, 2, 3])
    # a chunk where a member was not evaluated (the evaluation still compiling) does not count
    assert resume(3, unevaluated={(2, 0)}) == (30.0, {0.9: at[3], 0.95: at[3]}, [1, 2, 3])
    # the curve of a resumed run without a sweep (rows read back: sweep_value "") keeps its label
    import gfrl_jax.run as grun

    seen = []
    monkeypatch.setattr(grun, "plot_curves", lambda curves, path, **kw: seen.append(curves) or path)
    log = RunLogger(str(tmp_path), members)
    log.resume_from(3, SUCCESS_THRESHOLDS)
    log.plot()
    assert list(seen[-1]) == ["mean over seeds"] and sorted(seen[-1]["mean over seeds"]) == [100, 200, 300]


def _rows(run_dir, max_chunk=2):
    with open(os.path.join(run_dir, "metrics.csv")) as f:
        return {(r["chunk"], r["member"]): r for r in csv.DictReader(f) if int(r["chunk"]) <= max_chunk}


def test_background_eval_trains_the_same(first_run, tiny_cfg, workdir):
    """`eval_in_background` only moves the eval compile off the wall clock: the same program (no recompile), the
    same training metrics chunk for chunk, and the last chunk is always evaluated."""
    ref = _rows(tiny_cfg.run_dir)  # read before the resume test appends chunk 3
    cfg = dataclasses.replace(tiny_cfg, eval_in_background=True, run_dir=str(workdir / "bg"))
    s = train(cfg, progress=False)
    rows = _rows(cfg.run_dir)
    assert rows.keys() == ref.keys()
    for k, r in rows.items():
        for name in ("train/critic_loss", "train/actor_loss", "train/reward", "reward/total"):
            assert r[name] == ref[k][name], (k, name)
    assert rows[("2", "0")]["eval/success"] != ""  # the last chunk evaluates whether or not the compile finished
    assert s["eval_success"] == first_run["eval_success"]
    assert "eval" in s["compile_s"]


def test_eval_grip_closing_counts_closing_commands(first_run, tiny_cfg):
    """`eval/grip_closing` is the share of evaluation steps whose gripper command (the action's last dim) is > 0:
    1 for a policy that always closes, 0 for one that never does, whatever the env does."""
    from gfrl_jax.evaluate import restore_run

    _, prog, runner, hps, desc, _ = restore_run(tiny_cfg.run_dir, eval_episodes=4)
    keys = jax.random.split(jax.random.PRNGKey(0), len(desc))

    def forced(grip):  # μ(s) = tanh(bias): no motion, the gripper command ±tanh(3) at every step
        def fix(path, x):
            names = [getattr(p, "key", None) for p in path]
            if names[-2:] == ["out", "kernel"] and "policy" in names:
                return jnp.zeros_like(x)
            if names[-2:] == ["out", "bias"] and "policy" in names:
                return jnp.zeros_like(x).at[..., -1].set(grip)
            return x

        actor = jax.tree_util.tree_map_with_path(fix, runner.agent.params.actor)
        return runner.agent.params.replace(actor=actor)

    for grip, expect in ((3.0, 1.0), (-3.0, 0.0)):
        res = prog.layout.to_host(prog.evaluate(forced(grip), keys, hps))
        np.testing.assert_array_equal(np.asarray(res["eval/grip_closing"]), expect)


def test_refuses_to_overwrite_a_run(first_run, tiny_cfg):
    with pytest.raises(FileExistsError, match="--resume"):
        train(tiny_cfg, progress=False)


def test_eval_and_render(first_run, tiny_cfg):
    from gfrl_jax.evaluate import evaluate_run

    out = evaluate_run(tiny_cfg.run_dir, episodes=4)
    assert len(out["members"]) == 4
    with pytest.raises(ValueError, match="language-conditioned run.*prior 'demos'"):  # a demo-conditioned run
        evaluate_run(tiny_cfg.run_dir, episodes=4, paraphrase=True)
    with open(os.path.join(tiny_cfg.run_dir, "eval.json")) as f:
        assert json.load(f)["episodes"] == 4
    assert all(0.0 <= m["eval/grip_closing"] <= 1.0 for m in out["members"])
    from gfrl_jax.render import load_rollout, render_saved, rollout_runs, save_rollout

    # the two-stage path of a machine without OpenGL: roll out (and save) there, render elsewhere; three episodes
    # side by side, the first successful one kept
    r, r0 = rollout_runs(tiny_cfg.run_dir, [1, 0], seed=3, tries=3)  # one restore, one compile for both members
    assert (r["member"], r0["member"]) == (1, 0) and r0["tries"] == 3
    assert r0["keypoints"].shape == r["keypoints"].shape
    if r0["try_index"] == r["try_index"]:  # the same key: the same resets, so the same try starts the same
        np.testing.assert_array_equal(r0["keypoints"][0], r["keypoints"][0])
        assert r0["demo_index"] == r["demo_index"]
    with pytest.raises(ValueError, match=r"member must be an int in \[0, 3\]"):
        rollout_runs(tiny_cfg.run_dir, [4])
    assert r["tries"] == 3 and 0 <= r["try_index"] < 3 and r["success_rate"] in (0.0, 1 / 3, 2 / 3, 1.0)
    assert r["success"] == (r["success_rate"] > 0) and (r["success"] or r["try_index"] == 0)
    T = r["keypoints"].shape[0]
    assert r["keypoints"].shape == (T, tiny_cfg.num_keypoints, 3) and r["poses"]["qpos"].shape[0] == T
    assert r["prior"] is not None and r["prior"].ndim == 3 and r["prior"].shape[-1] == 3  # the demo set's [T, N, 3]
    path = save_rollout(os.path.join(tiny_cfg.run_dir, "roll.npz"), r)
    back = load_rollout(path)
    assert back["task"] == "pick_place" and back["member"] == 1 and back["success"] == r["success"]
    assert (back["tries"], back["try_index"], back["success_rate"]) == (3, r["try_index"], r["success_rate"])
    for k, v in r["poses"].items():
        np.testing.assert_array_equal(back["poses"][k], v)
    np.testing.assert_array_equal(back["keypoints"], r["keypoints"])
    np.testing.assert_array_equal(back["prior"], r["prior"])
    assert {"flow/frame", "subgoal", "success", "reward/total"} <= set(r["metrics"])  # per frame, as the env gave
    assert sorted(back["metrics"]) == sorted(r["metrics"])
    for k, v in r["metrics"].items():
        assert v.shape == (T,)
        np.testing.assert_array_equal(back["metrics"][k], v)
    assert back["metrics"]["success"][-1] == float(r["success"])
    assert back["env_overrides"]["num_keypoints"] == tiny_cfg.num_keypoints
    with pytest.raises(ValueError, match="ends in .npz"):
        save_rollout(os.path.join(tiny_cfg.run_dir, "roll.mp4"), r)
    try:
        import mujoco

        rd = mujoco.Renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 8, 8)
        rd.close()
    except Exception as e:  # no offscreen GL on this machine
        pytest.skip(f"MuJoCo renderer unavailable: {e}")
    video = render_saved(path, str(os.path.join(tiny_cfg.run_dir, "v.gif")))
    assert os.path.getsize(video) > 1000


def test_render_args_checked(tmp_path, capsys):
    from gfrl_jax.cli import main

    assert main(["render"]) == 2
    assert "exactly one of --run-dir" in capsys.readouterr().err
    assert main(["render", "--run-dir", str(tmp_path), "--rollout", "x.npz"]) == 2
    assert main(["render", "--rollout", str(tmp_path / "missing.npz")]) == 2
    assert "no rollout file" in capsys.readouterr().err
    assert main(["render", "--run-dir", str(tmp_path), "--tries", "0"]) == 2  # stopped before the run's restore
    assert "tries must be an int >= 1" in capsys.readouterr().err


def test_make_rollout_compiles_once_for_every_members_params():
    """`render.make_rollout`: one trace for several params (members of a run), each episode as a NumPy loop of the
    same toy env gives it, and the first successful try kept."""
    from typing import NamedTuple

    from gfrl_jax.render import make_rollout, rollout

    class Pose(NamedTuple):
        qpos: jax.Array
        mocap_pos: jax.Array
        mocap_quat: jax.Array

    class State(NamedTuple):
        pipeline_state: Pose
        metrics: dict
        info: dict

    def state(q, demo):
        return State(Pose(q, jnp.zeros((1, 3)), jnp.zeros((1, 4))),
                     {"episode_success": (q[0] > 1.0).astype(jnp.float32), "x": q[0]}, {"demo_index": demo})

    class Toy:  # x starts in [0, 1) and moves by the action; success: x > 1 at the last step
        episode_length = 4

        def reset(self, key):
            return state(jnp.array([jax.random.uniform(key), 0.0]), jax.random.randint(key, (), 0, 9))

        def step(self, s, a):
            return state(s.pipeline_state.qpos + a, s.info["demo_index"])

        def keypoints(self, s):
            return jnp.zeros((2, 3)) + s.pipeline_state.qpos[0]

    traces = []

    def policy(params, s, k):
        traces.append(1)
        return params["v"] * jnp.array([1.0, 0.0])

    run = make_rollout(Toy(), policy, tries=3)
    key = jax.random.PRNGKey(1)
    still, moving = run({"v": jnp.float32(0.0)}, key), run({"v": jnp.float32(0.1)}, key)
    assert len(traces) == 1  # the second member reused the first's program
    assert still.success_rate == 0.0 and not still.success and still.try_index == 0
    k_reset = [jax.random.split(k)[0] for k in jax.random.split(key, 3)]
    x0 = np.array([float(jax.random.uniform(k)) for k in k_reset])
    ok = x0 + 4 * 0.1 > 1.0  # the NumPy reference of the 4 steps
    assert ok.any() and not ok.all()  # this key's tries differ, so the kept one is a choice
    assert moving.success_rate == pytest.approx(ok.mean()) and moving.try_index == int(np.argmax(ok))
    assert bool(moving.success)
    xs = x0[moving.try_index] + 0.1 * np.arange(5)
    np.testing.assert_allclose(moving.keypoints[:, 0, 0], xs, rtol=1e-5)
    np.testing.assert_allclose(moving.metrics["x"], xs, rtol=1e-5)
    assert moving.poses["qpos"].shape == (5, 2) and moving.poses["mocap_quat"].shape == (5, 1, 4)
    single = rollout(Toy(), lambda s, k: jnp.array([0.3, 0.0]), k_key := jax.random.PRNGKey(1))
    x1 = float(jax.random.uniform(jax.random.split(k_key)[0]))
    assert single.try_index == 0 and bool(single.success) == (x1 + 1.2 > 1.0)


def test_rollout_keeps_the_first_successful_try():
    from gfrl_jax.render import first_success

    assert first_success(np.array([False, False, True, True])) == 2
    assert first_success(np.array([True, False])) == 0
    assert first_success(np.zeros(5, bool)) == 0  # none: the first episode


def test_tied_carries_keep_values_and_are_batched_per_member():
    from gfrl_jax.train import _tied_to

    tree = (jnp.zeros(3), jnp.array([True, False]), jnp.int32(7), jnp.array([-1.5, jnp.inf]))
    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    out = jax.vmap(lambda k: _tied_to(k, tree))(keys)  # a member-independent tree comes out batched over members
    for x, y in zip(jax.tree_util.tree_leaves(tree), jax.tree_util.tree_leaves(out), strict=True):
        assert y.shape == (4, *x.shape) and y.dtype == x.dtype
        np.testing.assert_array_equal(y, np.broadcast_to(x, y.shape))
    typed = jax.random.split(jax.random.key(1), 2)  # new-style typed keys too
    assert jax.vmap(lambda k: _tied_to(k, jnp.ones(2)))(typed).shape == (2, 2)
