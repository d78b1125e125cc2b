#!/bin/bash
# chapter 04's budget knobs, measured: one process at a time, one thread, nice 5
export OMP_NUM_THREADS=1
D='{"discrete_actions": true, "frame_skip": 3, "max_negative_steps": 50}'
C='{"frame_skip": 3, "max_negative_steps": 50}'
cd data/runs/chapter04_pilots
/usr/bin/time -v nice -n 5 python -m racelab train dqn --env racelab/TileRace-v0 --track generated --steps 3000 --seed 0 --out budget_dqn --env-kwargs "$D" --update-every 4 > /dev/null 2> budget_dqn/time.txt
/usr/bin/time -v nice -n 5 python -m racelab train sac --env racelab/TileRace-v0 --track generated --steps 2000 --seed 0 --out budget_sac --env-kwargs "$C" --batch-size 64 --buffer-size 150000 --update-every 4 > /dev/null 2> budget_sac/time.txt
/usr/bin/time -v nice -n 5 python -m racelab train ppo --env racelab/TileRace-v0 --track generated --steps 3000 --seed 0 --out budget_ppo --env-kwargs "$D" > /dev/null 2> budget_ppo/time.txt
