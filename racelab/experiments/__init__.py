"""The experiment runners behind the command line: driving and evaluation, demonstrations,
training, sweeps and reports, benchmarks, the quickstart and the SB3 comparisons.

May import every layer below it (sim, envs, control, agents); nothing below imports it.
"""
