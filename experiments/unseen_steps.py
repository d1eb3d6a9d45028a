"""How often a saved rollout's tracked keypoints are all hidden: the steps at which eq. 4 has no observed point
and the env pays R_δ = 0 (``flow/unseen``, since 2026-12-24; before, a generated prior paid them in full).

    python experiments/unseen_steps.py results/*/rollout_*.npz

Per rollout: its task, the share of steps with no keypoint visible both in the first frame and then, and the
fewest such keypoints at any step; then how many of the rollouts have any such step.
"""

from __future__ import annotations

import argparse

import numpy as np
from rollout_metrics import seen_counts  # the sibling script: the same count of compared points


def unseen_share(keypoints: np.ndarray) -> tuple[float, int]:
    """``(share of steps with no point visible now and in frame 0, fewest such points)`` of ``[T + 1, N, 3]``."""
    both = seen_counts(keypoints)
    return float(np.mean(both == 0)), int(both.min())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("rollouts", nargs="+", help="rollout .npz files (gfrl render --rollout-out, --rollout)")
    a = ap.parse_args()
    from gfrl_jax.render import load_rollout

    print("| rollout | task | steps unseen | fewest visible |\n|---|---|---|---|")
    hit = 0
    for path in a.rollouts:
        r = load_rollout(path)
        share, fewest = unseen_share(r["keypoints"])
        hit += share > 0
        print(f"| {path} | {r['task']} | {share:.3f} | {fewest} |")
    print(f"\n{hit} of {len(a.rollouts)} rollouts have a step with no visible keypoint")


if __name__ == "__main__":
    main()
