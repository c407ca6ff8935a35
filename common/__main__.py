"""`trajlib model` / `python -m common`: print the robot model as the code sees it."""

from __future__ import annotations

import argparse

import numpy as np

from .kinematics import feet_body, pinocchio_model
from .model import JOINT_NAMES, LEGS, load_model, standing_pose


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="trajlib model", description=
                                 "Print the LittleDog model loaded from common/littledog.urdf: "
                                 "mass, joint limits, peak torques, standing pose and its foot positions.")
    ap.parse_args(argv)
    m = load_model()
    pm = pinocchio_model()
    print(f"URDF: {m.urdf_path}")
    print(f"total mass: {m.total_mass:.4f} kg (Pinocchio {pm.total_mass():.4f} kg)")
    print(f"{'joint':<24}{'min':>8}{'max':>8}{'effort':>8}{'stand':>8}")
    q = standing_pose()
    for i, n in enumerate(JOINT_NAMES):
        print(f"{n:<24}{m.q_min[i]:>8.2f}{m.q_max[i]:>8.2f}{m.effort[i]:>8.3f}{q[i]:>8.2f}")
    feet = feet_body(q)
    print("standing feet (body frame, m):")
    for leg, f in zip(LEGS, feet):
        print(f"  {leg:<12} {np.array2string(f, precision=4)}")
    print(f"standing body height over flat ground: {-feet[:, 2].mean() + m.foot_radius:.4f} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
