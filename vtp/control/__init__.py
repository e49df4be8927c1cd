"""Closing the loop: model-predictive control in the data scene with a learned model (`vtp control`).

scene.py (the data scene stepped by arm actions), kinematics.py (link positions from proprioception),
models.py (the learned model's feedback rollouts; the simulator as the privileged model), planner.py (CEM),
tasks.py (touch, avoid: goals, costs, judgement), controllers.py (planner, random, reactive), loop.py (the
10 Hz loop), diagnostics.py (the model's error along the executed trajectories), report.py, cli.py.
"""
