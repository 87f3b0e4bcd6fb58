"""PyTorch training for ami-swarm: MAPPO victims, evaluation and export. Imports the
``epuck_sim`` core, never ROS."""
