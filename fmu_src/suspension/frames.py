"""Rotations in plain floats: the chassis frame's orientation and its hold over a step.

Tuples of tuples rather than numpy: these run at every integration stage of a rotating
chassis, where numpy's call overhead costs more than the arithmetic.
"""

import math


def euler_to_matrix(roll, pitch, yaw):
    """Chassis-to-world rotation R = Rz(yaw) Ry(pitch) Rx(roll) (ISO 8855), rows of R."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    return ((cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
            (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
            (-sp, cp * sr, cp * cr))


def matrix_to_euler(R):
    """(roll, pitch, yaw) of R = Rz(yaw) Ry(pitch) Rx(roll); pitch in [-pi/2, pi/2]."""
    sp = -R[2][0]
    pitch = math.asin(-1.0 if sp < -1.0 else (1.0 if sp > 1.0 else sp))
    return math.atan2(R[2][1], R[2][2]), pitch, math.atan2(R[1][0], R[0][0])


def rotation(x, y, z):
    """Rotation matrix of the rotation vector (x, y, z) (Rodrigues), rows."""
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < 1e-300:
        return ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    kx, ky, kz = x / angle, y / angle, z / angle
    s, c = math.sin(angle), math.cos(angle)
    v = 1.0 - c
    return ((c + kx * kx * v, kx * ky * v - kz * s, kx * kz * v + ky * s),
            (ky * kx * v + kz * s, c + ky * ky * v, ky * kz * v - kx * s),
            (kz * kx * v - ky * s, kz * ky * v + kx * s, c + kz * kz * v))


def apply(R, v):
    """R v."""
    a, b, c = R
    return (a[0] * v[0] + a[1] * v[1] + a[2] * v[2], b[0] * v[0] + b[1] * v[1] + b[2] * v[2],
            c[0] * v[0] + c[1] * v[1] + c[2] * v[2])


def apply_transpose(R, v):
    """R^T v."""
    return (R[0][0] * v[0] + R[1][0] * v[1] + R[2][0] * v[2],
            R[0][1] * v[0] + R[1][1] * v[1] + R[2][1] * v[2],
            R[0][2] * v[0] + R[1][2] * v[1] + R[2][2] * v[2])


def multiply(A, B):
    """A B."""
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = B
    return tuple((a0 * b00 + a1 * b10 + a2 * b20, a0 * b01 + a1 * b11 + a2 * b21,
                  a0 * b02 + a1 * b12 + a2 * b22) for a0, a1, a2 in A)


def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
