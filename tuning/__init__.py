"""Experiment files -> Ray Tune / RLlib PPO: the `drs` command line, stoppers, callbacks."""
