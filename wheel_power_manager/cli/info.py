"""``wpm info VEHICLE``: print a vehicle config as the core sees it."""

from __future__ import annotations

import argparse

import numpy as np

from ..config import load_vehicle
from ..core.loads import normal_loads_n


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("vehicle", help="vehicle YAML path or shipped name (man_10t_8x8, ...)")


def run(args: argparse.Namespace) -> int:
    v = load_vehicle(args.vehicle)
    rz = normal_loads_n(v)
    print(f"{v.name}: {v.n_axles} axles, {v.n_wheels} wheels, {v.mass_kg:.0f} kg, "
          f"weight {v.weight_n / 1000:.1f} kN")
    print(f"{'wheel':<10} {'joint':<24} {'x_m':>7} {'y_m':>7} {'r_m':>6} {'Rz_kN':>7}")
    for i, name in enumerate(v.wheel_names):
        print(f"{name:<10} {v.joint_names[i]:<24} {v.wheel_x_m[i]:7.3f} {v.wheel_y_m[i]:7.3f} "
              f"{v.rolling_radius_m[i]:6.3f} {rz[i] / 1000:7.2f}")
    print(f"sum of static loads {np.sum(rz) / 1000:.2f} kN")
    return 0
