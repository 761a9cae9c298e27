"""Physics trials: the cell in MuJoCo, closed-loop picks from the camera to the crate.

``model``  the MuJoCo cell (FR3 + Franka hand from franky-sim, soil, crate, free bodies), settling
``engine`` executing a sequence plan (1 kHz joint targets, joint impedance, force-limited hand)
``trial``  one trial: seeded scene -> render -> perceive -> plan_sequence -> execute -> outcomes
"""
