#!/bin/bash
# Training speed of DQN, PPO and SAC on TileRace-v0 frames (chapter 04), from the repository root: one
# process at a time, one thread, each cut after 170 s; the rates come from the env_step and wall_s columns
# of each run's in_progress/log.csv (copied to speed_*/ with losses.csv and run.json).
export OMP_NUM_THREADS=1
D='{"discrete_actions": true, "frame_skip": 3, "max_negative_steps": 50}'
C='{"frame_skip": 3, "max_negative_steps": 50}'
timeout 170 python -m racelab train dqn --env racelab/TileRace-v0 --track carracing --steps 1000000 --seed 0 \
  --out data/runs/chapter04_pilots/speed_dqn --env-kwargs "$D" > /dev/null 2>&1
timeout 170 python -m racelab train ppo --env racelab/TileRace-v0 --track carracing --steps 1000000 --seed 0 \
  --out data/runs/chapter04_pilots/speed_ppo --env-kwargs "$D" > /dev/null 2>&1
timeout 170 python -m racelab train sac --env racelab/TileRace-v0 --track carracing --steps 1000000 --seed 0 \
  --out data/runs/chapter04_pilots/speed_sac --env-kwargs "$C" --batch-size 64 --buffer-size 150000 > /dev/null 2>&1
