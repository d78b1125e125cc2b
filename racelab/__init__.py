"""racelab: a 2D racing simulator with a Gymnasium API, for a course on RL in autonomous racing.

Importing racelab registers the environment ids: `ENV_IDS`, racelab's simulator, and `EXTERNAL_IDS`,
Gymnasium's CarRacing-v3 wrapped for chapter 04; the simulator itself is imported on the first
`gymnasium.make`.
"""
import gymnasium

ENV_IDS = {
    "racelab/Race-v0": "racelab.envs.setups:make_race",
    "racelab/F1Tenth-v0": "racelab.envs.setups:make_f1tenth",
    "racelab/F1TenthReal-v0": "racelab.envs.setups:make_f1tenth_real",
    "racelab/F1TenthGenerated-v0": "racelab.envs.generated_tracks:make_f1tenth_generated",
    "racelab/SparseRace-v0": "racelab.envs.setups:make_sparse",
    "racelab/DeepRacer-v0": "racelab.envs.setups:make_deepracer",
    "racelab/DeepRacer-v1": "racelab.envs.setups:make_deepracer_v1",
    "racelab/TileRace-v0": "racelab.envs.setups:make_tiles",
    "racelab/TileRace-v1": "racelab.envs.setups:make_tiles_v1",
}
# Gymnasium's own CarRacing-v3 with paper 003's preprocessing: not racelab's simulator (no RaceEnv info),
# and needs Box2D (pinned in requirements.txt).
EXTERNAL_IDS = {"racelab/CarRacingFrames-v0": "racelab.envs.carracing:make_carracing"}

for _id, _entry_point in {**ENV_IDS, **EXTERNAL_IDS}.items():
    if _id not in gymnasium.registry:
        gymnasium.register(id=_id, entry_point=_entry_point)
