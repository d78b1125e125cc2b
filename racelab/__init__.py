"""racelab: a 2D racing simulator with a Gymnasium API, for a course on RL in autonomous racing.

Importing racelab registers the environment ids (`racelab.envs.setups.ENV_IDS`); the simulator itself
is imported on the first `gymnasium.make`.
"""
import gymnasium

ENV_IDS = {
    "racelab/Race-v0": "racelab.envs.setups:make_race",
    "racelab/F1Tenth-v0": "racelab.envs.setups:make_f1tenth",
    "racelab/F1TenthGenerated-v0": "racelab.envs.generated_tracks:make_f1tenth_generated",
    "racelab/SparseRace-v0": "racelab.envs.setups:make_sparse",
    "racelab/DeepRacer-v0": "racelab.envs.setups:make_deepracer",
    "racelab/TileRace-v0": "racelab.envs.setups:make_tiles",
    "racelab/CarRacingFrames-v0": "racelab.envs.carracing:make_carracing",  # needs requirements-box2d.txt
}

for _id, _entry_point in ENV_IDS.items():
    if _id not in gymnasium.registry:
        gymnasium.register(id=_id, entry_point=_entry_point)
