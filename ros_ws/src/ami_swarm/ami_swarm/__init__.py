"""Deployment of the AMI attack on an e-puck2 swarm (nodes, policy runtime, replay)."""
