"""The Gymnasium environments on top of the simulator: `RaceEnv`, its sensors, rewards, the
papers' setups and wrappers.

May import: Gymnasium, `racelab.sim`, `racelab.paths` and itself. Never torch, the controllers,
the agents or the experiments (tests/test_layers.py checks).
"""
