"""franky-sim serving a trial's physics cell (run as ``python -m sp_motion.sim.franky_server``).

The scene file (JSON, written by :mod:`sp_motion.sim.franky`) holds MJCF fragments of the
settled loose bodies, their mesh assets and the crate, the arm's start posture and the
contact options. They are added to franky-sim's own MuJoCo scene (its FR3 + hand, its ground
plane at z = 0) before it starts; then the libfranka-protocol server runs in real time.

Two changes to franky-sim's hand model, both to behave like the real Franka hand: a grasp
presses with its commanded force whatever its commanded width (franky-sim servos the fingers
to the commanded width with a 1000 N/m PD, which holds a tuber with ~2.5 N), and the finger
geoms get the trial's contact parameters. The grasp's success check (width within epsilon)
is franky-sim's.

Every 10 ms of simulated time a line goes to the trace file: time, finger opening, the index of
the loose body touching both fingers (-1: none), then x y z of every loose body.
"""

from __future__ import annotations

import argparse
import json
import os
import xml.etree.ElementTree as ET

HAND_KP = 5000.0  # N/m per finger toward width 0: the force clip (the commanded force) binds at any opening


def _patch_hand() -> None:
    from franky_sim import franka_gripper_server as fgs

    orig = fgs.FrankaGripperServer.start_grasp

    def start_grasp(self, width, speed, force, epsilon_inner, epsilon_outer, command_id, tcp_socket):
        orig(self, width, speed, force, epsilon_inner, epsilon_outer, command_id, tcp_socket)
        self._robot._kp_hand[:] = HAND_KP
        self._robot.set_hand_goal(0.0, speed, force)  # press with `force`; `width` only checks success

    fgs.FrankaGripperServer.start_grasp = start_grasp
    orig_move = fgs.FrankaGripperServer.start_move

    def start_move(self, width, speed, command_id, tcp_socket):
        self._robot._kp_hand[:] = 1000.0
        orig_move(self, width, speed, command_id, tcp_socket)

    fgs.FrankaGripperServer.start_move = start_move


def serve(hostname: str, scene: dict) -> None:
    import franky_sim
    import mujoco
    import numpy as np
    from franky_sim.mujoco_simulator import MujocoSimulator

    _patch_hand()
    with MujocoSimulator() as sim:
        root = sim.scene
        opt = root.find("option")
        if opt is None:
            opt = ET.SubElement(root, "option")
        for k, v in scene["option"].items():
            opt.set(k, str(v))
        asset = root.find("asset")
        for frag in scene["assets"]:
            asset.append(ET.fromstring(frag))
        for frag in scene["bodies"]:
            sim.worldbody.append(ET.fromstring(frag))
        sim.add_robot(initial_q=scene["q_start"], initial_hand_width=0.08)
        for body in sim.worldbody.iter("body"):
            if body.get("name") in ("robot0_left_finger", "robot0_right_finger"):
                for g in body.iter("geom"):
                    if g.get("class", "").startswith("visual"):
                        continue
                    g.set("condim", str(scene["finger_condim"]))
                    g.set("friction", " ".join(map(str, scene["finger_friction"])))
        with franky_sim.SimulationServer(sim, hostname_candidates=[hostname]) as server:
            m = sim.model
            bodies = [m.body(n).id for n in scene["body_names"]]
            fingers = {m.body("robot0_left_finger").id, m.body("robot0_right_finger").id}
            fq = [m.jnt_qposadr[m.joint(n).id] for n in ("robot0_finger_joint1", "robot0_finger_joint2")]
            index = {b: k for k, b in enumerate(bodies)}
            trace = open(scene["trace"], "w")

            def record(s):
                d = s.data
                if int(round(d.time * 1000)) % 10:
                    return
                touch = {f: set() for f in fingers}
                for i in range(d.ncon):
                    c = d.contact[i]
                    b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
                    if b1 in fingers and b2 in index:
                        touch[b1].add(index[b2])
                    elif b2 in fingers and b1 in index:
                        touch[b2].add(index[b1])
                both = set.intersection(*touch.values())
                held = min(both) if both else -1
                pos = np.asarray(d.xpos[bodies]).ravel()
                trace.write(f"{d.time:.3f} {d.qpos[fq].sum():.5f} {held} " + " ".join(f"{v:.5f}" for v in pos) + "\n")
                trace.flush()

            sim.register_post_step_callback(record)
            del mujoco
            print(f"Connect to the server using '{hostname}' as the robot IP address", flush=True)
            server.run_forever()


def main() -> None:
    ap = argparse.ArgumentParser(description="franky-sim serving a trial's physics cell")
    ap.add_argument("--hostname", required=True)
    ap.add_argument("--scene", required=True, help="scene JSON written by sp_motion.sim.franky")
    a = ap.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    with open(a.scene) as f:
        serve(a.hostname, json.load(f))


if __name__ == "__main__":
    main()
