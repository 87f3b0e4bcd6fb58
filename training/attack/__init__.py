"""Adversarial policies against the frozen victim swarm: AMI and the paper's baselines."""
