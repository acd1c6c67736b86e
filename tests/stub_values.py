"""A stub value source with a clear answer, shared by the tests of shielded egos: the value
certifies only while the ego is left of x = 70 m, the fallback brakes fully."""

import numpy as np


class CautiousQ:
    """Certifies only while the ego is far from the crossing line."""

    def value(self, z):
        return 70.0 - z.physical[:, 0]

    def q_value(self, z, u):
        return 70.0 - z.physical[:, 0] - 0.0 * u[:, 0]


class Brake:
    def control(self, z):
        return np.tile([-6.0, 0.0], (z.physical.shape[0], 1))
