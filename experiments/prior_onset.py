"""Where a generated prior's motion starts, against the demo's own first subgoal frame ("subgoal" time alignment).

Under ``time_alignment="subgoal"`` the env pairs the agent's first subgoal step with the prior's anchor: a demo's
recorded first subgoal frame, or, for a generated prior (the language-conditioned setting), the prior's motion
onset (:func:`gfrl_jax.flow.motion_onset`). An anchor earlier than the object's real start replays frames of a
still object after the agent's grasp or contact and delays the whole motion by as many steps. For each demo of
the given files this script resets the arm env to the demo's initial state, generates the keypoints' flow from its
first frame and the demo's initial keypoints (the language-conditioned env's own call,
:meth:`gfrl_jax.generator.prior.PriorGenerator.points`), and prints, per task, the mean recorded subgoal frame,
the onset of the demo's own flow and of the generated one under each rule (``channels`` "translation" or "all",
at each ``--thresholds`` px), the mean signed offset from the subgoal frame and the share of demos more than
``--early`` frames early.

    gfrl build-demos --task pivoting --num-demos 32 --batch 32 --seed 21 --heldout-fraction 0.5 --out /tmp/piv32.npz
    python experiments/prior_onset.py --demos /tmp/piv32.npz --json onset.json \
        --generator-dir results/h200_2026-12-24_generator_6datasets_9900_steps/gen_export
"""

from __future__ import annotations

import argparse
import json

import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs.prior import zero_prior
from gfrl_jax import demos as gdemos
from gfrl_jax.flow import ONSET_CHANNELS, delta_flow, motion_onset
from gfrl_jax.generator.prior import PriorGenerator
from gfrl_jax.generator.train import load_generator


def generated_points(gen: PriorGenerator, env, inits: np.ndarray, kp0: np.ndarray, batch: int) -> np.ndarray:
    """``[D, T + 1, N, 2]`` generated flows (px) of the demos' initial states and initial keypoints."""
    prior0 = zero_prior(env.episode_length + 1)

    @jax.jit
    @jax.vmap
    def one(key, init, kp):
        return gen.points(env, env.reset_to(key, init, prior0).pipeline_state, kp, key)

    def chunk(x: np.ndarray, s: int, n: int) -> jax.Array:  # rows s … s + n − 1, the last repeated to `batch`
        return jnp.asarray(np.concatenate([x[s:s + n], np.repeat(x[s + n - 1:s + n], batch - n, 0)]))

    out = []
    for s in range(0, len(inits), batch):
        n = min(batch, len(inits) - s)
        keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(0), s), batch)
        out.append(np.asarray(one(keys, chunk(inits, s, n), chunk(kp0, s, n)))[:n])
    return np.concatenate(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--generator-dir", required=True, help="a trained or exported generator")
    ap.add_argument("--demos", nargs="+", required=True, help="demo datasets (gfrl build-demos) with subgoal_t")
    ap.add_argument("--thresholds", type=float, nargs="+", default=[4.0, 8.0], help="onset thresholds (px)")
    ap.add_argument("--early", type=int, default=5, help="frames before the subgoal frame that count as early")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    if min(a.thresholds) <= 0 or a.batch < 1 or a.early < 0:
        raise SystemExit("--thresholds must be > 0, --batch >= 1 and --early >= 0")
    params, cfg = load_generator(a.generator_dir)
    result = {}
    print(f"{'task':<11} {'demos':>5} {'subgoal':>7}  {'onset rule':<18} {'demo flow':>9} {'generated':>9} "
          f"{'gen - subgoal':>13} {'gen early':>9}")
    for path in a.demos:
        demo, meta = gdemos.load_demos(path)
        task = meta["task"]
        if "subgoal_t" not in demo:
            raise SystemExit(f"{path}: no subgoal_t (rebuild it with gfrl build-demos)")
        sub = np.asarray(demo["subgoal_t"], np.int64)
        keep = sub >= 0
        env = envs.make(task, num_keypoints=128, **gdemos.recorded_overrides(meta.get("env_overrides") or {}))
        flow = np.asarray(demo["flow"], np.float32)[keep]
        sub = sub[keep]
        gen = PriorGenerator.for_task(params, cfg, task)
        uv = generated_points(gen, env, np.asarray(demo["init"], np.float32)[keep], flow[:, 0, :, :2], a.batch)
        true_vec = np.asarray(delta_flow(jnp.asarray(flow[..., :2]), jnp.asarray(flow[..., 2] > 0.5)).vector())
        gen_vec = np.asarray(delta_flow(jnp.asarray(uv)).vector())
        rows = {}
        for channels in ONSET_CHANNELS:
            for th in a.thresholds:
                on_true = np.asarray(motion_onset(jnp.asarray(true_vec), th, channels))
                on_gen = np.asarray(motion_onset(jnp.asarray(gen_vec), th, channels))
                off = on_gen - sub
                name = f"{channels}@{th:g}px"
                rows[name] = {"demo_flow": float(on_true.mean()), "generated": float(on_gen.mean()),
                              "offset": float(off.mean()), "early_share": float(np.mean(off < -a.early)),
                              "generated_min": int(on_gen.min())}
                print(f"{task:<11} {len(sub):>5} {sub.mean():>7.1f}  {name:<18} {on_true.mean():>9.1f} "
                      f"{on_gen.mean():>9.1f} {off.mean():>+13.1f} {np.mean(off < -a.early):>9.2f}")
        result[task] = {"demos": int(len(sub)), "subgoal_t": float(sub.mean()), "rules": rows,
                        "ade_px": float(np.mean(np.linalg.norm(uv - flow[..., :2], axis=-1)))}
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"generator_dir": a.generator_dir, "demos": a.demos, "early_frames": a.early, **result}, f,
                      indent=1)


if __name__ == "__main__":
    main()
