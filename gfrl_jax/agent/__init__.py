"""The DrQv2-style agent of GenFlowRL (Sec. 3.3) and its on-device n-step replay buffer."""

from gfrl_jax.agent.drqv2 import (
    Agent,
    AgentConfig,
    AgentParams,
    AgentState,
    correlated_noise,
    explore_action,
    linear_schedule,
    make_agent,
    policy_sample,
)
from gfrl_jax.agent.networks import Actor, Critic
from gfrl_jax.agent.replay import (
    NStepBatch,
    ReplayState,
    Transition,
    nstep_gather,
    replay_bytes_per_step,
    replay_init,
    replay_insert,
    replay_sample,
    sample_indices,
)

__all__ = [
    "Actor",
    "Agent",
    "AgentConfig",
    "AgentParams",
    "AgentState",
    "Critic",
    "NStepBatch",
    "ReplayState",
    "Transition",
    "correlated_noise",
    "explore_action",
    "linear_schedule",
    "make_agent",
    "nstep_gather",
    "policy_sample",
    "replay_bytes_per_step",
    "replay_init",
    "replay_insert",
    "replay_sample",
    "sample_indices",
]
