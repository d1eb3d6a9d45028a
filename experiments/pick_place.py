"""Issue 2's learning experiment: demo-conditioned GenFlowRL on PickNPlace, 3 seeds vmapped in one program, and
the pure sparse reward baseline (PSR: β = 0, no flow term) run the same way beside it.

    python experiments/pick_place.py --out-dir runs/exp_pick_place           # GPU: preset h100
    python experiments/pick_place.py --preset quick --out-dir /tmp/pp          # CPU smoke run

Each run stops early once every seed's held-out success reaches `--stop-at` (wall-clock to 90 % / 95 % and env
steps are recorded by the run itself). Prints one Markdown table row per run for RESULTS.md.
"""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np
import tyro


@dataclasses.dataclass(frozen=True)
class Args:
    preset: str = "h100"
    out_dir: str = "runs/exp_pick_place"
    num_seeds: int = 3
    total_env_steps: int = 0
    """0: the preset's."""
    stop_at: float = 0.95
    max_wall_s: float = 600.0
    """Wall-clock budget per run, compilation included (the issue's 10 minutes); 0: none."""
    baselines: tuple[str, ...] = ("genflowrl", "psr")
    """Which runs: genflowrl (β = 0.75) and/or psr (β = 0)."""
    num_envs: int = 0
    """0: the preset's."""


def main(a: Args) -> list[dict]:
    from gfrl_jax.config import preset
    from gfrl_jax.run import train

    base = preset(a.preset)
    over = {"num_seeds": a.num_seeds, "stop_at_success": a.stop_at, "max_wall_s": a.max_wall_s}
    if a.total_env_steps:
        over["total_env_steps"] = a.total_env_steps
    if a.num_envs:
        over["num_envs"] = a.num_envs
    rows = []
    for name in a.baselines:
        beta = {"genflowrl": 0.75, "psr": 0.0}[name]
        cfg = dataclasses.replace(base, beta=beta, run_dir=os.path.join(a.out_dir, name), **over)
        s = train(cfg)
        succ = np.array(s["eval_success"])
        rows.append({"run": name, "beta": beta, **s})
        print(f"| {name} | {s['device']} | {len(succ)} | {s['eval_episodes']} | "
              f"{' / '.join(f'{100 * x:.1f}' for x in succ)} | {100 * succ.mean():.1f} | "
              f"{s['env_steps_per_member']:.3g} | {s['wall_s']:.0f} | {json.dumps(s['time_to'])} |", flush=True)
    os.makedirs(a.out_dir, exist_ok=True)
    with open(os.path.join(a.out_dir, "results.json"), "w") as f:
        json.dump(rows, f, indent=2, default=str)
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
