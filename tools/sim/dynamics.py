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

N_STATE = 17  # for 4 rotors: 13 + n_rotors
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
        self.rotors = [tuple(float(c) for c in row) for row in model.rotor_pos]
        self.yaw_km = [float(d) * model.k_m for d in model.yaw_dir]
        self.k_eta = float(model.k_eta)
        self.thrust_scale = 1.0  # available thrust relative to nominal (e.g. battery sag)
        self.c_d = tuple(float(c) for c in model.c_d)
        self.J = [float(v) for v in self.inertia.ravel()]
        self.Ji = [float(v) for v in self.inv_inertia.ravel()]
        self.inv_tau = 1.0 / model.tau_m

    def derivative(self, s: np.ndarray, w_cmd, wind) -> np.ndarray:
        """ds/dt (17,) for state s (17,), commanded rotor speeds (4,) rad/s, wind NED (3,) m/s
        (sequences of floats or arrays).

        Written on Python floats: for a 4-rotor vehicle this is several times faster than
        small-array numpy.
        """
        md = self.model
        (_, _, pz, vx, vy, vz, w, x, y, z, p, q, r, *rot) = s.tolist()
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
        k_eta = self.k_eta * self.thrust_scale
        fx = fy = fz = mx = my = mz = 0.0
        aero = self.aero
        if aero:
            wn, we, wd = wind
            ax = vx - wn
            ay = vy - we
            az = vz - wd
            # airspeed in body axes: R^T (v - wind)
            bx = r00 * ax + r10 * ay + r20 * az
            by = r01 * ax + r11 * ay + r21 * az
            bz = r02 * ax + r12 * ay + r22 * az
            speed = math.sqrt(bx * bx + by * by + bz * bz)
            cdx, cdy, cdz = self.c_d
            fx = -speed * cdx * bx
            fy = -speed * cdy * by
            fz = -speed * cdz * bz
            k_d, k_z, k_h, k_flap = md.k_d, md.k_z, md.k_h, md.k_flap
        for i, wi in enumerate(rot):
            rx, ry, rz = self.rotors[i]
            t = k_eta * wi * wi  # thrust along -z body
            hx = hy = 0.0
            hz = -t
            if aero:
                # local airspeed at the rotor hub: v_b + omega x r_i
                lx = bx + q * rz - r * ry
                ly = by + r * rx - p * rz
                lz = bz + p * ry - q * rx
                hx = -k_d * wi * lx  # rotor drag (H force)
                hy = -k_d * wi * ly
                hz -= k_z * wi * lz + k_h * (lx * lx + ly * ly)  # induced inflow, transl. lift
                if k_flap:
                    # rotorpy (FLU): -k_flap w (v_i x e_z); in FRD +k_flap w (v_i x e_z)
                    mx += k_flap * wi * ly
                    my -= k_flap * wi * lx
            fx += hx
            fy += hy
            fz += hz
            # r x F and the rotor drag torque about body z
            mx += ry * hz - rz * hy
            my += rz * hx - rx * hz
            mz += rx * hy - ry * hx + self.yaw_km[i] * wi * wi

        m = self.m
        Fx = r00 * fx + r01 * fy + r02 * fz
        Fy = r10 * fx + r11 * fy + r12 * fz
        Fz = r20 * fx + r21 * fy + r22 * fz + m * GRAVITY
        if pz >= -GROUND_EPS and Fz > 0.0:
            Fz = 0.0  # ground normal force cancels the net downward force
        # Euler: I dw = M - w x (I w)
        J = self.J
        jx = J[0] * p + J[1] * q + J[2] * r
        jy = J[3] * p + J[4] * q + J[5] * r
        jz = J[6] * p + J[7] * q + J[8] * r
        tx = mx - (q * jz - r * jy)
        ty = my - (r * jx - p * jz)
        tz = mz - (p * jy - q * jx)
        Ji = self.Ji
        inv_tau = self.inv_tau
        out = [
            vx,
            vy,
            vz,
            Fx / m,
            Fy / m,
            Fz / m,
            # quaternion kinematics: 0.5 q * (0, omega)
            0.5 * (-x * p - y * q - z * r),
            0.5 * (w * p + y * r - z * q),
            0.5 * (w * q - x * r + z * p),
            0.5 * (w * r + x * q - y * p),
            Ji[0] * tx + Ji[1] * ty + Ji[2] * tz,
            Ji[3] * tx + Ji[4] * ty + Ji[5] * tz,
            Ji[6] * tx + Ji[7] * ty + Ji[8] * tz,
        ]
        for wc, wi in zip(w_cmd, rot, strict=True):
            out.append((wc - wi) * inv_tau)
        return np.array(out)

    def rk4(self, s: np.ndarray, w_cmd: np.ndarray, wind: np.ndarray, dt: float) -> np.ndarray:
        """One classical Runge-Kutta step of dt s with constant inputs; renormalizes q."""
        f = self.derivative
        w_cmd = [float(v) for v in w_cmd]
        wind = [float(v) for v in wind]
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
