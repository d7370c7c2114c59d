"""Rig files made from a few numbers: the bridge segment rigs of ``deploy/rigs/bridge*.toml``
(``co3mandr docs`` writes them; a test checks they are fresh).

A bridge segment (a box 2 m wide, 6 m long, 0.5 m deep, 12.5 kg a module) carried over a gap
by modules on both banks: on each bank (x = -5 m and +5 m) posts along the gap's length, two
modules a post (a high one at 5 m, a low one at 4 m). A post's high module pulls the far edge
of the segment's top, its low module the near edge of its bottom, so that the cables cross
under the segment and hold it in all six coordinates (a suspended rig: gravity keeps every
cable taut). Its workspace runs across the gap and up (x, z); along the gap (y) the cables,
nearly square to it, hold the segment where it is but cannot move it (5 cm either way). Four
posts of a bank share a module computer (``computer``: eight modules on one field bus along
the bank), every ``posts / 4``-th post: the 32-module rig is four module computers, each of
every other post of its bank, so that when one is lost the posts left still hold every part of
the segment (with a computer of four neighbouring posts instead, the 24 left cannot carry it:
the QP has no answer, and the rig goes SAFE).
"""

from __future__ import annotations

import math

WIDTH, LENGTH, DEPTH = 2.0, 6.0, 0.5  # m: the segment's box (x, y, z)
BANK = 5.0  # m: each bank's posts stand at x = -BANK and +BANK
SPAN = 14.0  # m: the length along y over which a bank's posts stand
HIGH, LOW = 5.0, 4.0  # m: the exit heights of a post's two modules
MASS_PER_MODULE = 12.5  # kg of segment each module carries
GROUND = 0.3  # m: where the segment's COM rests (its half depth above the ground at 0.05)
HOLD = 1.8  # m: the COM's hold height
OMEGA = 3.0  # rad/s: the pose loop's natural frequency


def bridge_rig_text(n_modules: int) -> str:
    """The bridge segment rig of ``n_modules`` (a multiple of 4: two banks, two a post)."""
    if n_modules < 8 or n_modules % 4:
        raise ValueError(f"a bridge rig has two banks of posts with two modules each: a "
                         f"multiple of 4 from 8, not {n_modules}")
    posts = n_modules // 4  # a bank's
    computers = max(1, posts // 4)  # a bank's: four posts each, interleaved
    mass = MASS_PER_MODULE * n_modules
    ixx = mass / 12.0 * (LENGTH**2 + DEPTH**2)
    iyy = mass / 12.0 * (WIDTH**2 + DEPTH**2)
    izz = mass / 12.0 * (WIDTH**2 + LENGTH**2)
    omega, zeta = OMEGA, 0.8  # rad/s and damping ratio of the pose loop, on every axis
    kp = [omega**2 * mass] * 3 + [omega**2 * i for i in (ixx, iyy, izz)]
    kd = [2.0 * zeta * omega * mass] * 3 + [2.0 * 0.6 * omega * i for i in (ixx, iyy, izz)]
    ki = [k * 0.3 for k in kp]
    lines = [
        f"# A bridge segment of {mass:.0f} kg ({WIDTH:g} x {LENGTH:g} x {DEPTH:g} m) carried "
        f"over a gap by {n_modules} modules:",
        f"# {posts} posts on each bank (x = -{BANK:g} and +{BANK:g} m), two modules a post "
        f"(exits at {HIGH:g} and {LOW:g} m), every {computers}. post",
        "# of a bank on one module computer. Made by co3mandr/bringup/rigs.py (`co3mandr docs` "
        "writes it anew).",
        f'name = "bridge{n_modules}"', 'dof = "6dof"', "",
        "[payload]", f'mass = "{mass:g} kg"',
        f"inertia = [{ixx:.1f}, {iyy:.1f}, {izz:.1f}]", "com = [0.0, 0.0, 0.0]",
        f"home_position = [0.0, 0.0, {GROUND:g}]", "",
        "[module_defaults]", 'cable_ea = "2e5 N"', 't_min = "30 N"', 't_max = "1500 N"',
        'tension_rate_max = "5000 N/s"', 'drum_radius = "60 mm"', "belt_ratio = 6.0",
        'torque_constant = "0.5 N*m/A"', 'rotor_inertia = "2.0e-4 kg*m^2"',
        'drum_inertia = "1.0e-3 kg*m^2"', 'current_limit = "40 A"',
        'friction_coulomb = "15 N"', 'hardware = "sim"', ""]
    for bank, x, name in ((-1, -BANK, "w"), (1, BANK, "e")):
        for k in range(posts):
            y = -SPAN / 2 + SPAN * (k + 0.5) / posts
            heading = math.degrees(math.atan2(-y, -x))  # facing the gap's middle
            along = max(-LENGTH / 2, min(LENGTH / 2, y * LENGTH / SPAN))
            for level, z, attach in (("high", HIGH, (-bank * WIDTH / 2, along, DEPTH / 2)),
                                     ("low", LOW, (bank * WIDTH / 2, along, -DEPTH / 2))):
                lines += ["[[modules]]", f'id = "{name}{k + 1:02d}-{level}"',
                          f"base = [{x:g}, {y:.3f}, 0.0]", f'heading = "{heading:.2f} deg"',
                          f"exit = [0.0, 0.0, {z:g}]",
                          f"attachment = [{attach[0]:g}, {attach[1]:.3f}, {attach[2]:g}]",
                          f'computer = "{name}{k % computers + 1}"']
    lines += ["", "[qp]", 'backend = "daqp"',
              "wrench_weights = { x = 1.0, y = 1.0, z = 1.0, rx = 1.0, ry = 1.0, rz = 1.0 }",
              "tension_weight = 1e-3", "", "[rates]", 'qp = "500 Hz"', 'tension = "1 kHz"', "",
              "[control]", f"hold_position = [0.0, 0.0, {HOLD:g}]",
              f"pose_kp = [{', '.join(f'{v:.0f}' for v in kp)}]",
              f"pose_ki = [{', '.join(f'{v:.0f}' for v in ki)}]",
              f"pose_kd = [{', '.join(f'{v:.0f}' for v in kd)}]", 'pose_source = "mocap"', "",
              "[workspace]", "min = [-1.5, -0.05, 0.6]", "max = [1.5, 0.05, 3.0]", "",
              "[sim]", 'ground_z = "0.3 m"', ""]
    return "\n".join(lines)


BRIDGE_SIZES = (16, 32, 64)
"""The bridge rigs of ``deploy/rigs``."""
