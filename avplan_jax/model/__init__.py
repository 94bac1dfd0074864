"""Planner models: ResNet backbones and the trajectory head."""
