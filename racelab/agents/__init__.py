"""Compact from-scratch PyTorch agents that speak only Gymnasium.

One file per algorithm family, each read top to bottom; the few shared pieces (replay buffer,
MLP builder, evaluation, seeding, checkpoints) live in `racelab.agents.common`, and what the agents
that learn from camera frames share (paper 003's CNN, the frame replay) in `racelab.agents.frames`.
Nothing is imported here, so ``import racelab`` stays light: import the module you need, e.g.
``from racelab.agents.sac import SAC, SACConfig, train``.
"""
