"""Pipeline: the main job over the stages, its profiles and time estimates, and the runner of
the live ROS 2 graph."""
