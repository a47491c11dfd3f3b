"""Rigid-body quadrotor dynamics (rotorpy's model) in NED/FRD, with a fixed-step RK4.

The state derivative is rotorpy's `Multirotor._s_dot_fn` (thrust k_eta w^2, yaw torque k_m w^2,
parasitic drag, rotor drag/H force, induced inflow, translational lift, blade flapping, first-order
motor speed dynamics, ground normal force) rewritten in NED/FRD without per-call scipy objects:
rotorpy's `Multirotor.step` calls `solve_ivp` on every step and its derivative costs about 150 us,
too slow for a 250 Hz loop at several times real time; this one is checked against rotorpy's in
tests/sim/test_dynamics.py.

State vector s (17,): position NED (0:3) m, velocity NED (3:6) m/s, attitude quaternion
NED->FRD w x y z (6:10), body rates FRD (10:13) rad/s, rotor speeds (13:17) rad/s.
"""

from __future__ import annotations

import math

import numpy as np

from .vehicles import GRAVITY, VehicleModel

N_STATE = 17
#: Height (m, NED z) at or below which the vehicle touches the ground (ground plane z = 0).
GROUND_EPS = 1e-3


class Dynamics:
    """Precomputed constants of one vehicle and its derivative/integration functions."""

    def __init__(self, model: VehicleModel, aero: bool = True):
        self.model = model
        self.aero = aero
        self.m = model.mass
        self.inertia = np.array(model.inertia, dtype=float)
        self.inv_inertia = np.linalg.inv(self.inertia)
        self.rx, self.ry, self.rz = (np.array(model.rotor_pos[:, i]) for i in range(3))
        self.yaw_km = model.yaw_dir * model.k_m
        self.k_eta = model.k_eta

    def derivative(self, s: np.ndarray, w_cmd: np.ndarray, wind: np.ndarray) -> np.ndarray:
        """ds/dt (17,) for state s (17,), commanded rotor speeds (4,) rad/s, wind NED (3,) m/s."""
        md = self.model
        w, x, y, z = s[6], s[7], s[8], s[9]
        # rotation FRD -> NED
        r00 = 1 - 2 * (y * y + z * z)
        r01 = 2 * (x * y - w * z)
        r02 = 2 * (x * z + w * y)
        r10 = 2 * (x * y + w * z)
        r11 = 1 - 2 * (x * x + z * z)
        r12 = 2 * (y * z - w * x)
        r20 = 2 * (x * z - w * y)
        r21 = 2 * (y * z + w * x)
        r22 = 1 - 2 * (x * x + y * y)
        p, q, r = s[10], s[11], s[12]
        rot = s[13:17]
        rot2 = rot * rot
        thrust = self.k_eta * rot2  # (4,) N along -z body

        fx = fy = 0.0
        fz = -float(thrust.sum())
        # moments of the thrust alone (force (0, 0, -T) at (rx, ry, rz)): r x F
        mx = -float(self.ry @ thrust)
        my = float(self.rx @ thrust)
        mz = float(self.yaw_km @ rot2)
        if self.aero:
            ax = s[3] - wind[0]
            ay = s[4] - wind[1]
            az = s[5] - wind[2]
            # airspeed in body axes: R^T (v - wind)
            bx = r00 * ax + r10 * ay + r20 * az
            by = r01 * ax + r11 * ay + r21 * az
            bz = r02 * ax + r12 * ay + r22 * az
            speed = math.sqrt(bx * bx + by * by + bz * bz)
            fx -= speed * md.c_d[0] * bx
            fy -= speed * md.c_d[1] * by
            fz -= speed * md.c_d[2] * bz
            # local airspeed at each rotor hub: v_b + omega x r_i
            lx = bx + q * self.rz - r * self.ry
            ly = by + r * self.rx - p * self.rz
            lz = bz + p * self.ry - q * self.rx
            hx = -md.k_d * rot * lx
            hy = -md.k_d * rot * ly
            hz = -md.k_z * rot * lz
            if md.k_h:
                hz = hz - md.k_h * (lx * lx + ly * ly)  # translational lift (upwards, -z)
            fx += float(hx.sum())
            fy += float(hy.sum())
            fz += float(hz.sum())
            # moments of the H forces: r x H
            mx += float(self.ry @ hz - self.rz @ hy)
            my += float(self.rz @ hx - self.rx @ hz)
            mz += float(self.rx @ hy - self.ry @ hx)
            if md.k_flap:
                # rotorpy (FLU): -k_flap w (v_i x e_z); in FRD this is +k_flap w (v_i x e_z)
                mx += md.k_flap * float(rot @ ly)
                my -= md.k_flap * float(rot @ lx)

        # world force
        Fx = r00 * fx + r01 * fy + r02 * fz
        Fy = r10 * fx + r11 * fy + r12 * fz
        Fz = r20 * fx + r21 * fy + r22 * fz + self.m * GRAVITY
        if s[2] >= -GROUND_EPS and Fz > 0.0:
            Fz = 0.0  # ground normal force cancels the net downward force

        ds = np.empty(N_STATE)
        ds[0:3] = s[3:6]
        ds[3] = Fx / self.m
        ds[4] = Fy / self.m
        ds[5] = Fz / self.m
        # quaternion kinematics: 0.5 q * (0, omega)
        ds[6] = 0.5 * (-x * p - y * q - z * r)
        ds[7] = 0.5 * (w * p + y * r - z * q)
        ds[8] = 0.5 * (w * q - x * r + z * p)
        ds[9] = 0.5 * (w * r + x * q - y * p)
        # Euler: I dw = M - w x (I w)
        J = self.inertia
        jx = J[0, 0] * p + J[0, 1] * q + J[0, 2] * r
        jy = J[1, 0] * p + J[1, 1] * q + J[1, 2] * r
        jz = J[2, 0] * p + J[2, 1] * q + J[2, 2] * r
        tx = mx - (q * jz - r * jy)
        ty = my - (r * jx - p * jz)
        tz = mz - (p * jy - q * jx)
        Ji = self.inv_inertia
        ds[10] = Ji[0, 0] * tx + Ji[0, 1] * ty + Ji[0, 2] * tz
        ds[11] = Ji[1, 0] * tx + Ji[1, 1] * ty + Ji[1, 2] * tz
        ds[12] = Ji[2, 0] * tx + Ji[2, 1] * ty + Ji[2, 2] * tz
        ds[13:17] = (w_cmd - rot) / md.tau_m
        return ds

    def rk4(self, s: np.ndarray, w_cmd: np.ndarray, wind: np.ndarray, dt: float) -> np.ndarray:
        """One classical Runge-Kutta step of dt s with constant inputs; renormalizes q."""
        f = self.derivative
        k1 = f(s, w_cmd, wind)
        k2 = f(s + (0.5 * dt) * k1, w_cmd, wind)
        k3 = f(s + (0.5 * dt) * k2, w_cmd, wind)
        k4 = f(s + dt * k3, w_cmd, wind)
        out = s + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
        out[6:10] /= math.sqrt(float(out[6:10] @ out[6:10]))
        return out

    def ground_contact(self, s: np.ndarray, friction: float = 0.3) -> bool:
        """Project the state onto the ground plane if it touches it; True if on the ground.

        Like rotorpy's `_handle_vehicle_on_ground`: clamp height, no downward velocity,
        horizontal velocity damped by `friction` per step, body rates zeroed, attitude
        levelled keeping the heading. Modifies s in place.
        """
        if s[2] < -GROUND_EPS or s[5] < -1e-6:
            return False
        s[2] = 0.0
        s[5] = 0.0
        s[3:5] *= 1.0 - friction
        s[10:13] = 0.0
        w, x, y, z = s[6:10]
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        s[6:10] = (math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw))
        return True
