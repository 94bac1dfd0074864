"""avplan_jax: what sensor data do we need to train an AV motion planner?"""
