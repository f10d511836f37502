"""Kinematics, G-code and timing on a long path: IK, FK, write_program, read_program,
machining_time on 1M points (override with the first argument). Prints wall times."""

from __future__ import annotations

import sys
import time

import numpy as np

from ofdpath.machine.gcode import read_program, write_program
from ofdpath.machine.ik import fk, ik
from ofdpath.machine.machines import load_machine
from ofdpath.machine.timing import machining_time


def path(n: int):
    """A zigzag of tracks over a wavy 100×100 mm patch, axis along the normal."""
    tracks = max(1, int(np.sqrt(n) / 4))
    per = n // tracks
    n = tracks * per
    u = np.tile(np.linspace(-50, 50, per), tracks)
    v = np.repeat(np.linspace(-50, 50, tracks), per)
    u = np.where((np.arange(n) // per) % 2 == 1, -u, u)  # zigzag
    z = 5 * np.sin(u / 15) * np.cos(v / 20)
    zu = 5 / 15 * np.cos(u / 15) * np.cos(v / 20)
    zv = -5 / 20 * np.sin(u / 15) * np.sin(v / 20)
    normal = np.column_stack([-zu, -zv, np.ones(n)])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    cc = np.column_stack([u, v, z])
    link = np.zeros(n, np.int8)
    link[::per] = 2
    return cc, normal, link


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 1_000_000
    machine = load_machine("haas-vf2tr")
    r = 2.0
    cc, normal, link = path(n)
    n = len(cc)
    tip = cc + r * normal - r * normal
    safe = float(np.linalg.norm(cc, axis=1).max() + 10)
    rows = []

    def timed(name, fn):
        t0 = time.perf_counter()
        out = fn()
        rows.append((name, time.perf_counter() - t0))
        return out

    joints = timed("ik", lambda: ik(machine, tip, normal, tool_radius_mm=r))
    tip2, axis2 = timed("fk", lambda: fk(machine, joints))
    timing = timed("machining_time", lambda: machining_time(machine, cc, joints, 35.0, link,
                                                            safe_z_mm=safe))
    feed_in = np.concatenate([[35.0], timing.feed_mm_s])
    text = timed("write_program", lambda: write_program(joints, feed_in, link, machine=machine,
                                                        safe_z_mm=safe))
    text93 = timed("write_program G93", lambda: write_program(
        joints, feed_in, link, machine=machine, safe_z_mm=safe, feed_mode="inverse-time"))
    moves = timed("read_program", lambda: read_program(text, machine))
    cut = ~moves.rapid
    print(f"points {n:,}  tracks {int((link == 2).sum())}  program {len(text) / 1e6:.1f} MB "
          f"({text.count(chr(10)):,} lines; G93 {len(text93) / 1e6:.1f} MB)")
    print(f"FK(IK) tip error {np.abs(tip2 - tip).max():.2e} mm, axis error "
          f"{np.abs(axis2 - normal).max():.2e}; read-back error "
          f"{np.abs(moves.joints[cut] - joints).max():.2e}")
    print(f"time eq 2.9 {timing.time_s:.1f} s (cut {timing.cut_time_s:.1f}, rapid "
          f"{timing.rapid_time_s:.1f}), with acceleration {timing.time_accel_s:.1f} s, "
          f"mean feed {timing.feed_mean_mm_s:.2f} mm/s")
    for name, sec in rows:
        print(f"{name:20s} {sec:7.3f} s")


if __name__ == "__main__":
    main()
