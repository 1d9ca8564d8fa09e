"""Platform lift and pitch from the rod extensions, and back (paper eq. 1, corrected).

``l1`` is the horizontal spacing of the cylinders (the paper calls it vertical, see
docs/paper-deviations.md). Works on floats and NumPy arrays alike.
"""

from __future__ import annotations

import numpy as np


def pitch_angle(x_front, x_rear, spacing):
    """Pitch angle theta [rad] = arctan((x1 - x2) / l1) (paper eq. 1); x [m], spacing [m]."""
    return np.arctan((np.asarray(x_front) - np.asarray(x_rear)) / spacing)


def lift(x_front, x_rear):
    """Platform lift z [m] = (x1 + x2) / 2 at the midpoint between the cylinders."""
    return 0.5 * (np.asarray(x_front) + np.asarray(x_rear))


def inverse_kinematics(z, theta, spacing):
    """Rod extensions (x1, x2) [m] for lift z [m] and pitch theta [rad]: z +/- (l1/2) tan(theta)."""
    half = 0.5 * spacing * np.tan(np.asarray(theta))
    return np.asarray(z) + half, np.asarray(z) - half
